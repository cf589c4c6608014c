"""Arduino bridge (the thesis sketch's ``angle , setpoint , millis`` lines): protocol and node."""
