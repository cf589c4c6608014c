"""Bosch BNO055 over UART (register protocol): protocol and node."""
