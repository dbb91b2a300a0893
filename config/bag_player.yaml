# bag_player: replays a recording on its topics with /clock (like `ros2 bag play`).
# `bag` is given on the command line (`-p bag:=PATH`, or `chair-perception play BAG`).
# `topics` (default: all) and `remap` ("from:=to" entries, default: none) are string arrays;
# they are left out here because a ROS parameter file cannot hold an empty array.
/**:
  ros__parameters:
    rate: 1.0                    # playback rate, > 0 (2.0 = twice as fast)
    loop: false                  # start again at the end; /clock jumps back and nodes reset
    start_offset_s: 0.0          # seconds into the recording to start from
    clock_topic: /clock          # publish the recorded time here; "" = no clock
    clock_rate_hz: 100.0         # /clock messages a second (wall clock)
    wait_for_subscribers_s: 0.0  # wait up to this long for subscribers before playing
    wait_for_every_topic: true   # ... on every played topic (launch --bag: only the graph's
                                 #   inputs and nodes, so unused recorded topics do not count)
    wait_for_inputs_of: []       # ... and until these nodes say (/diagnostics unmatched_inputs) that
                                 #   every published input matched them (launch --bag: the graph's)
    wait_settle_s: 1.0           # then this much longer, while the graph's nodes match
    pace_topic: ""               # "" = the recording's clock; launch --bag: /chairs, each
                                 #   cloud held until the graph has answered the one before
    pace_inputs: [/camera/points]  # the published topics held
    pace_timeout_s: 5.0          # the longest a cloud is held (a dropped one gets no answer)
    pace_lookahead_s: 0.5        # while a cloud is held, the other topics (odometry) play on this
                                 #   far past it: a cloud may wait for odometry recorded after the next
    pace_extrapolation_s: 0.02   # the preprocessor's max_extrapolation_s (launch --bag passes it): a cloud
                                 #   further past every odometry played is not waited for
    exit_on_end: true            # exit with code 0 when the recording ends (loop off)
