"""The node around a :class:`~free_common.hot_loop.HotLoop`: what the controller and the
simulator share beside their own logic.

:class:`HotLoopNode` is an rclpy ``Node`` whose kHz path runs in a loop thread of its own:

* :meth:`HotLoopNode.declare_hot_loop` declares the loop's scheduling parameters,
  ``loop_priority`` (SCHED_FIFO) and ``loop_nice`` (both read-only), and builds the loop;
* ``_log`` (for the node's pure-Python core) and ``drops`` (the node's own dropped inputs,
  per reason) log at a bounded rate, so a flood of bad messages cannot starve the loop
  through its logging (:mod:`free_common.diagnostics`);
* the loop stops first: at process exit (``on_exit``, before ``run_node`` flushes the
  publishers) and before the node is destroyed, so the thread never publishes through a
  node that is being torn down.

Why one piece: the two parameters must mean the same in every node that has a loop —
``free_bringup.graph.lockstep_composed`` hosts the simulator and the controller in one
process and applies the higher ``loop_priority`` and the lower ``loop_nice`` of the two —
and the shutdown order is the same for every loop thread.
"""
from __future__ import annotations

from rclpy.node import Node

from free_common.diagnostics import InputDrops, RateLimitedLog
from free_common.hot_loop import HotLoop
from free_common.param_table import HOT_LOOP_PARAMS
from free_common.params import declare_table


class HotLoopNode(Node):
    """A bench node with a :class:`HotLoop` (its ``loop``, built by :meth:`declare_hot_loop`)."""

    def __init__(self, node_name: str, **kwargs):
        super().__init__(node_name, **kwargs)
        self._log = RateLimitedLog(self.get_logger())
        self.drops = InputDrops(self.get_logger().warning)

    def declare_hot_loop(self, name: str) -> HotLoop:
        """Declare ``loop_priority`` and ``loop_nice`` (read-only) and build the loop
        ``name`` (the loop thread's name and its log lines' prefix) as ``self.loop``."""
        v = declare_table(self, HOT_LOOP_PARAMS)   # free_common.param_table (the front end checks it too)
        self.loop = HotLoop(self, name, priority=v['loop_priority'], nice=v['loop_nice'])
        return self.loop

    def on_exit(self):
        """Process exit (free_common.node_main): stop the loop before the publishers are flushed."""
        self.loop.stop()

    def destroy_node(self):
        self.loop.stop()
        super().destroy_node()
