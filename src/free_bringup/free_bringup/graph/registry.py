"""Graphs by name: ``GRAPHS`` for the launcher, launch files and experiments, and their
open-loop variants (no controller) used by open-loop experiments (kind ``sweep``)."""
from __future__ import annotations

from typing import Callable

from free_bringup.graph.rig import module_graph, rig_graph
from free_bringup.graph.sim import sim_graph, sim_sweep_graph
from free_bringup.graph.spec import NodeSpec

GRAPHS: dict[str, Callable[[dict], list[NodeSpec]]] = {'sim': sim_graph, 'rig': rig_graph, 'module': module_graph}
# Keyed like GRAPHS.  A rig variant needs an open-loop rig graph (not yet).
OPEN_LOOP_GRAPHS: dict[str, Callable[[dict], list[NodeSpec]]] = {'sim': sim_sweep_graph}
