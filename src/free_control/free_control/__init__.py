"""PID and cubic-trajectory control of FREE rotation, controller node and tuning tools."""
