"""chair_perception: find chairs with a noisy time-of-flight camera on a moving robot."""

__version__ = "0.1.0"
