"""The names of the transform topics and their type (no imports: every module may take them).
"""

STATIC_TF_TOPIC = "/tf_static"
TF_TOPIC = "/tf"
TF_TYPE = "tf2_msgs/msg/TFMessage"
