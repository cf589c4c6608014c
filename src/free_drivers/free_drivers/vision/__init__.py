"""Camera tracking of the FREE end cap (issue 13), plain Python (numpy / OpenCV, no rclpy).

* (images <-> numpy: :mod:`free_common.image_msg`, shared with the simulated camera)
* :mod:`.capture`     frame sources: V4L2/USB device, video file, folder of photos
* :mod:`.calibration` intrinsics, cap-plane pose, known-length scale, zero angle; YAML
* :mod:`.tracker`     indicator-line angle -> rotation, marker ring scale -> extension
* :mod:`.fusion`      IMU-rate rotation with camera drift correction (stamped, latency-aware)
"""
