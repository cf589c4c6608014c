"""FREE bench shared core (no simulation, no hardware): the topic contract and its QoS,
units, raw CDR encoders, the hot loop and the node around it, parameter declaration,
diagnostics helpers, run-directory checks and the one ``run_node`` every bench node's
``main`` goes through."""
