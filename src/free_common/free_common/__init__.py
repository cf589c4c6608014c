"""FREE bench shared core (no simulation, no hardware): the topic contract and its QoS,
units, raw CDR encoders, the hot loop, parameter declaration, diagnostics helpers and the
one ``run_node`` every bench node's ``main`` goes through."""
