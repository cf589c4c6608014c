"""Rig drivers: TR regulators via NI USB-6001 DAQ, serial IMUs, four-FREE module commander."""
