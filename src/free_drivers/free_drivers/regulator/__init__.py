"""Enfield TR pressure regulators through NI USB-6001 DAQs: backends, scaling, safety logic, node."""
