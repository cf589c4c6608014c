"""Camera measurement of the FREE end cap: protocol-free logic (numpy / OpenCV, no rclpy) and
the nodes that adapt it.

* (images <-> numpy: :mod:`free_common.image_msg`, shared with the simulated camera)
* :mod:`.capture`     frame sources: V4L2/USB device, video file, folder of photos
* :mod:`.calibration` intrinsics, cap-plane pose, known-length scale, zero angle; YAML
* :mod:`.tracker`     indicator-line angle -> rotation, marker ring scale -> extension
* :mod:`.fusion`      IMU-rate rotation with camera drift correction (stamped, latency-aware)
* nodes: :mod:`.camera_node`, :mod:`.camera_tracker_node`, :mod:`.rotation_fusion_node`,
  :mod:`.image_compressor_node`; CLI: :mod:`.calibrate_cli`
"""
