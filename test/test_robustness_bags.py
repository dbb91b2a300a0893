"""Damaged recordings through the command line: `chair-perception play` and `detect`.

Each says what is wrong in one line (no traceback), salvages what can be read, and exits
non-zero when nothing could be read. Everything runs as subprocesses, all started at once.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from rostest_utils import REPO, fake_models, node_env, private_domain, write_recording

from chair_perception.io.bags import BagWriter

pytestmark = pytest.mark.graph


def _truncate(src: Path, dst: Path, fraction: float) -> Path:
    data = next(src.glob("*.mcap")).read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


def _corrupt(src: Path, dst: Path) -> Path:
    data = bytearray(next(src.glob("*.mcap")).read_bytes())
    mid = len(data) // 2
    data[mid:mid + 64] = bytes(64)
    dst.write_bytes(bytes(data))
    return dst


def make_bags(tmp: Path) -> dict[str, tuple[Path, str]]:
    """name -> (path, what is expected: 'salvage' | 'unreadable' | 'no_topics' | 'ok')."""
    good = write_recording(tmp / "good", frames=30, shape=(12, 16), chunk_size=4096)
    bags: dict[str, tuple[Path, str]] = {"good": (good, "ok")}
    bags["truncated"] = (_truncate(good, tmp / "truncated.mcap", 0.6), "salvage")
    bags["corrupt chunk"] = (_corrupt(good, tmp / "corrupt.mcap"), "salvage")
    bags["truncated to the header"] = (_truncate(good, tmp / "stub.mcap", 0.01), "unreadable")
    garbage = tmp / "garbage.mcap"
    garbage.write_bytes(b"\x89MCAP0\r\n" + os.urandom(3000))
    bags["garbage"] = (garbage, "unreadable")
    empty = tmp / "empty.mcap"
    empty.write_bytes(b"")
    bags["empty file"] = (empty, "unreadable")
    (tmp / "empty_dir").mkdir()
    bags["empty folder"] = (tmp / "empty_dir", "unreadable")
    BagWriter(tmp / "no_messages").close()
    bags["no messages"] = (tmp / "no_messages", "unreadable")
    with BagWriter(tmp / "unknown") as w:
        w.write_raw("/weird", "fake_msgs/msg/Thing", b"\x00\x01\x00\x00", 10**9)
    bags["only unknown types"] = (tmp / "unknown", "unreadable")
    from chair_perception.io.messages import pose_to_odometry

    with BagWriter(tmp / "odom_only") as w:
        w.write_raw("/weird", "fake_msgs/msg/Thing", b"\x00\x01\x00\x00", 10**9)
        for i in range(10):
            w.write("/odom", pose_to_odometry(1 + 0.1 * i, [0, 0, 0], [0, 0, 0, 1]),
                    10**9 + i * 10**8)
    bags["unknown type and no clouds"] = (tmp / "odom_only", "no_topics")
    return bags


def cli(*args: str, domain: int) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "chair_perception.tools.cli", *args],
                            cwd=REPO, env=node_env(domain), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def problem_lines(stderr: str) -> list[str]:
    """Lines that report a problem (progress and ROS INFO lines aside)."""
    return [ln for ln in stderr.splitlines() if ln.strip() and "INFO" not in ln
            and " clouds in " not in ln and "clouds/s)" not in ln]


def test_play_and_detect_on_damaged_recordings(tmp_path: Path) -> None:
    bags = make_bags(tmp_path)
    params = tmp_path / "params.yaml"
    models = fake_models(tmp_path)
    params.write_text("".join(
        f"part_filter_{t}:\n  ros__parameters:\n    model_path: {p}\n    num_particles: 50\n"
        for t, p in models.items()
    ) + "voxel_preprocessor:\n  ros__parameters:\n    window_voxels: [5, 5, 3]\n")
    domain = private_domain()
    runs = {}
    for name, (path, _) in bags.items():
        out = tmp_path / f"{name.replace(' ', '_')}.jsonl"
        runs[name] = (
            cli("play", str(path), "--rate", "20", domain=domain),
            cli("detect", str(path), "--output", str(out), "--params", str(params), "--quiet",
                domain=domain),
            out,
        )
    failures = []
    for name, (play, detect, out) in runs.items():
        kind = bags[name][1]
        for verb, proc in (("play", play), ("detect", detect)):
            try:
                _, err = proc.communicate(timeout=120)
            except subprocess.TimeoutExpired:
                proc.kill()
                _, err = proc.communicate()
                failures.append(f"{verb} {name}: did not finish")
                continue
            code = proc.returncode
            lines = problem_lines(err)
            why = f"{verb} {name} (exit {code}):\n{err[-1500:]}"
            if "Traceback" in err:
                failures.append("traceback: " + why)
                continue
            if kind == "ok":
                if code != 0:
                    failures.append(why)
            elif kind == "unreadable" or (kind == "no_topics" and verb == "detect"):
                # Nothing could be read: non-zero, one line saying what is wrong.
                if code == 0 or len(lines) != 1:
                    failures.append(why)
            elif kind == "no_topics":  # play: /odom can still be played
                if code != 0:
                    failures.append(why)
            elif kind == "salvage":
                # What could be read is used; the damage is reported (one line for detect).
                if verb == "detect":
                    n = len(out.read_text().splitlines()) if out.exists() else 0
                    damage = [ln for ln in lines if "damaged" in ln or "truncated" in ln]
                    if code != 1 or n == 0 or len(damage) != 1:
                        failures.append(f"{why}\n{n} lines written")
                elif code not in (0, 1) or not any(
                        w in err for w in ("truncated", "damaged", "corrupt", "CRC")):
                    failures.append(why)
    assert not failures, "\n\n".join(failures)
    # The good recording gives one JSON line a cloud.
    lines = (tmp_path / "good.jsonl").read_text().splitlines()
    assert len(lines) >= 25 and all("chairs" in json.loads(x) for x in lines)
