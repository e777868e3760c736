"""Stage 4, mechanics: induced torque, friction, propeller load and inertia
(paper secs. "Torque computation" and "Load / Speed computation")."""
from __future__ import annotations

import jax.numpy as jnp

from .inputs import PlantInputs
from .params import PlantParams


def induced_torque(params: PlantParams, p, p_scav, g):
    """Sum over cylinders of M_ind = (p_cyl - p_scav) pi d^2/4 r (sin phi + ...) (N m).
    p, g: (C,); g is the lever arm from `kinematics.piston`."""
    return jnp.sum((p - p_scav) * params.piston_area * g, axis=-1)


def load_torque(params: PlantParams, omega, scale):
    """Propeller law M_load = k 30/pi n^2 (-sign n), scaled (load input x load faults)."""
    return -scale * params.prop_k * omega * jnp.abs(omega)


def friction_torque(params: PlantParams, omega):
    """Running friction torque (N m, >= 0) at speed omega (rad/s, either direction): the
    engine file's FMEP = a + b n + c n^2 (n in rpm; docs/physics.md "Friction") as a torque."""
    w = jnp.abs(omega)
    return params.fric_torque + w * (params.fric_torque_lin + w * params.fric_torque_quad)


def advance_speed(params: PlantParams, omega, m_ind, inputs: PlantInputs, load_mult=1.0):
    """Speed after one step of J d(omega)/dt = M_ind + M_fric + M_load.

    Friction opposes motion with the running mean effective pressure at the step's speed
    (`friction_torque`). At standstill it holds up to the sticking value and never exceeds
    the driving torque (the paper's min(M_fric, M_ind) rule), so friction alone cannot move
    a resting crank. A step whose friction and load would reverse the crank ends at rest
    instead.
    """
    m_load = load_torque(params, omega, inputs.load_scale * load_mult)
    m_ext = m_ind + m_load
    moving = omega != 0.0
    m_fric_run = -jnp.sign(omega) * friction_torque(params, omega)
    m_fric_rest = -jnp.sign(m_ext) * jnp.minimum(params.fric_torque_stand, jnp.abs(m_ext))
    m_fric = jnp.where(moving, m_fric_run, m_fric_rest)
    omega1 = omega + params.dt_s * (m_ext + m_fric) / params.inertia
    omega1 = jnp.where(moving & (omega1 * omega < 0.0), 0.0, omega1)
    return jnp.where(inputs.hold_speed > 0.5, omega, omega1)
