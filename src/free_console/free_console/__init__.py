"""Bench console: a live web page served by a node beside the graph (``./free console``).

Plain-Python logic (no rclpy): :mod:`.buffers` (rolling series), :mod:`.safety` (vent latch,
operate token, input checks), :mod:`.jointstate` (raw CDR decoding), :mod:`.runs` (runs/*),
:mod:`.program` (an experiment's commands, timed).  Adapters: :mod:`.node` (rclpy), :mod:`.page`
(NiceGUI).  See docs/console.md.
"""
