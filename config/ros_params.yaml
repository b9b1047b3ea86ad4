# Parameters of the imarker ROS 2 node (imarker-ros --ros-args --params-file config/ros_params.yaml, or
# ros2 launch ... params_file:=...). Keys nest like the CLI's YAML (imarker config --defaults);
# ROS has no null and no maps: "" / [] mean "none", per-id maps are "id:value" string arrays.
imarker:
  ros__parameters:
    mode: masking                  # masking | thresholding | temporal | spatial | printed
    camera: ""                     # intrinsics file; "" = take K/D from camera_info (normal case)
    marker:
      dictionary: DICT_ARUCO_ORIGINAL
      size: 0.07                   # default side length, metres
      sizes: ["3:0.05"]            # per-id side lengths, "id:metres"
      ids: [3, 7]                  # ids to report (and to publish ~/marker_<id>/pose for); [] = all
      frames: ["3:dock_marker"]    # per-id TF child frames; default imarker_<id>
      allow_mirrored: false
    reveal:
      masking:
        color: green
      thresholding:
        channel: gray
        method: adaptive
      temporal:
        align: auto
    postprocess:
      blur_kernel: 0
      open_kernel: 0
      roi: []                      # [] none, [x, y, w, h] rect, [cx, cy, r] circle
    image_transport: raw           # raw | compressed (read-only)
    qos_profile: auto              # auto | reliable | sensor_data | default | system_default (read-only)
    preset: imarker                # imarker | apriltag_ros (read-only; docs/ros.md)
    image_input: auto              # raw: image_raw (K, D) | rect: image_rect (P) | auto (read-only)
    image_is_rectified: false      # true: use camera_info P and no distortion
    publish_tf: true               # /tf needs tf2_ros (a full ROS 2 install)
    output_frame: ""               # "" = image frame; another frame needs tf2_ros
    camera_frame: camera           # frame_id when the image header has none
    sync:
      slop_s: 0.02                 # spatial mode: left/right stamp tolerance, s
      queue_size: 10
