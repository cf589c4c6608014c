"""Lumped dynamic model of a FREE (thesis ch. 2-3) -- the public API of free_sim's physics.

Pure Python, no rclpy.  The pieces live in small modules and are re-exported here:

* params.py     FreeParams, load_parameter_set, available_parameter_sets (YAML sets)
* equations.py  Eqs. (2.1) fiber_angle, (2.2) radius, (2.17)/(2.18) accelerations
* integrator.py FreeModel (fast fixed-step RK4, zero-order-hold pressure), simulate (solve_ivp)
* linear.py     Eqs. (3.16)-(3.19): linear_constants, linear_static, pressure_for_rotation,
                linear_state_space, and the nonlinear static_equilibrium

Sign convention: Γ is signed and γ = sign(Γ)·acos((L+s)cosΓ/L), so r > 0 always and a
FREE with Γ < 0 rotates positively (right-handed about +s) under positive pressure.
"""
from free_common.units import PSI
from free_sim.equations import (
                        ModelDomainError,
                        accelerations,
                        fiber_angle,
                        mechanical_energy,
                        pressure_loads,
                        radius,
                        twist_denominator,
)
from free_sim.integrator import FreeModel, simulate
from free_sim.linear import (
                        critical_pressure,
                        linear_constants,
                        linear_state_space,
                        linear_static,
                        pressure_for_rotation,
                        reachable_rotation,
                        static_equilibrium,
)
from free_sim.params import FreeParams, available_parameter_sets, default_params_path, load_parameter_set

__all__ = [
    'FreeParams', 'load_parameter_set', 'available_parameter_sets', 'default_params_path',
    'ModelDomainError', 'fiber_angle', 'radius', 'twist_denominator', 'pressure_loads',
    'accelerations', 'mechanical_energy', 'FreeModel', 'simulate', 'static_equilibrium',
    'linear_constants', 'linear_static', 'pressure_for_rotation', 'linear_state_space',
    'critical_pressure', 'reachable_rotation', 'PSI',
]
