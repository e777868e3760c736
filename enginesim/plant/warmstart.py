"""A running start's state (docs/physics.md "Running starts"): the engine as it runs steadily
on the propeller law at the starting speed, so that a scenario starting at speed does not
first lose a revolution's combustion. Each sealed cylinder holds the charge its steady
cycle has at that crank angle: the air trapped at closing, compressed and, past the start
of injection, burned and expanded. The receivers' lagged load is the indicated load of
that steady point. Computed once per initial condition, on the host in float64.
"""
from __future__ import annotations

import collections
import math
import threading
from types import SimpleNamespace

import jax
import numpy as np

from .fuel import LATE_RAD
from .kinematics import piston_sc
from .params import PlantParams
from .thermo import Powers

WALL_SHARE = 0.07    # estimate: wall heat's share of the fuel energy (6-7 % measured on the propeller curve)
BURN_DEG = 35.0      # estimate: the steady cycle's heat release, rectangular in crank angle from the SOI
N_SUB = 120          # sub-steps from the trapping angle to the cylinder's angle (at most about 2 deg each)
ITERATIONS = 2       # of each sub-step's energy balance
GEOMETRY = ("crank_radius", "rod_ratio", "clearance_volume", "piston_area")   # what `piston_sc` reads
REMEMBERED = 64      # `remembered_charge`'s most recent calls kept


def indicated_torque(params: PlantParams, omega: float, scale: float = 1.0) -> float:
    """N m the engine's cylinders give in steady running at omega (rad/s) on the propeller
    law scaled by `scale`: the load's torque plus friction's (`mechanics`)."""
    w = abs(omega)
    prop = scale * float(params.prop_k) * w * w
    fric = float(params.fric_torque) + w * (float(params.fric_torque_lin) + w * float(params.fric_torque_quad))
    return prop + fric


def steady_load(params: PlantParams, omega: float, scale: float = 1.0) -> float:
    """The receivers' lagged load (indicated power / rated power, `receivers.lag_load`) in
    steady running at omega (rad/s), limited to the receivers' table."""
    load = indicated_torque(params, omega, scale) * abs(omega) / float(params.rated_power)
    return min(max(load, 0.0), float(np.max(np.asarray(params.rec_load))))


def steady_fuel(params: PlantParams, omega: float, scale: float = 1.0) -> float:
    """kg of diesel per cylinder and cycle in steady running at omega: the rated fuel scaled by
    the indicated torque against the rated point's (an estimate: constant indicated efficiency)."""
    rated = indicated_torque(params, float(params.rated_omega))
    return float(params.rated_fuel) * indicated_torque(params, omega, scale) / rated


def host_thermo(params: PlantParams):
    """The species table (`thermo.Thermo`) as float64 numpy arrays, for the host's numpy
    computations of a running start."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), params.thermo)


def _overlap(a0, a1, b0, b1):
    """Length of the overlap of the intervals [a0, a1] and [b0, b1] (elementwise)."""
    return np.maximum(np.minimum(a1, b1) - np.maximum(a0, b0), 0.0)


def _air_and_burned(th, ndim: int):
    """f(air, burned, t) -> (gas constant, c_v, sensible energy) of air and burned gas at
    t (numpy, arrays of `ndim` dimensions): the bits of `thermo.mixture` and
    `thermo.energy` of (air, burned, 0, 0) (their zero species add exact zeros; both
    species' polynomials evaluated as one array, the same operations per element), with
    the powers of t taken once. The running start's set-up was most of a warm batch's
    (docs/performance.md)."""
    col = lambda a: np.asarray(a[:2], np.float64).reshape((2,) + (1,) * ndim)
    cv_c = [col(th.cv[:, j]) for j in range(4)]
    u_c = [col(th.u[:, j]) for j in range(4)]
    u_ref, cv_hi = col(th.u_ref), col(th.cv_hi)

    def f(air, burned, t):
        pw = Powers(t, np)
        p = pw.p
        cv = cv_c[0] + cv_c[1] * p[0] + cv_c[2] * p[1] + cv_c[3] * p[2]          # `thermo.species_cv`
        u = u_c[0] * p[0] + u_c[1] * p[1] + u_c[2] * p[2] + u_c[3] * p[3] - u_ref + cv_hi * pw.excess  # `species_u`
        total = air + burned
        r = (air * th.r[0] + burned * th.r[1]) / total
        return r, (air * cv[0] + burned * cv[1]) / total, air * u[0] + burned * u[1]
    return f


def sealed_charge(params: PlantParams, local, p_trap, t_trap, fuel_kg):
    """(mass kg, temperature K, burned gas kg, unburnt diesel kg), each shaped like `local`
    (rad after TDC; any shape, e.g. (K, C) for K initial conditions), float64: the
    cylinders at those local crank angles as the steady cycle has them. Air at p_trap and
    t_trap (Pa, K) is trapped at `params.trap_angle`; then the closed cylinder's energy
    changes by p dV and by the heat of fuel_kg of diesel released at a constant rate over
    BURN_DEG from the nominal SOI (less WALL_SHARE for the walls), limited to the air
    there. What of fuel_kg has not burned by the cylinder's angle is left unburnt, to burn
    in the first steps (`state.init_states`); a cylinder less than `fuel.LATE_RAD` past the
    SOI holds none, as its injection still starts (late) in the first step. p_trap, t_trap
    and fuel_kg broadcast against `local` (e.g. (K, 1)). Meaningful for sealed cylinders
    only (trap angle to exhaust opening). Elementwise +, -, x, / and sqrt only past the
    sines and cosines, so an initial condition's charge has the same bits whatever else is
    computed with it."""
    th = host_thermo(params)
    local = np.asarray(local, np.float64)
    trap = float(params.trap_angle)
    two_pi = 2.0 * math.pi
    end = np.where(local >= trap, local, local + two_pi)       # unwrapped: trap < end < 2 pi + EVO
    frac = (np.arange(N_SUB + 1, dtype=np.float64) / N_SUB).reshape((-1,) + (1,) * local.ndim)
    angles = trap + (end - trap) * frac                        # (N_SUB + 1, *local.shape)
    geometry = SimpleNamespace(**{k: float(getattr(params, k)) for k in GEOMETRY})
    vol = piston_sc(geometry, np.sin(angles), np.cos(angles), xp=np)[1]
    soi = two_pi + float(params.soi_angle)
    burn = math.radians(BURN_DEG)
    afr = float(params.comb.afr[0])
    heat = float(params.lhvs[0]) * (1.0 - WALL_SHARE)
    air = np.asarray(p_trap, np.float64) * vol[0] / (float(th.r[0]) * np.asarray(t_trap, np.float64))
    burned = np.zeros_like(air)
    temp = np.broadcast_to(np.asarray(t_trap, np.float64), air.shape)
    fuel_kg = np.where(end > soi + LATE_RAD, np.asarray(fuel_kg, np.float64), 0.0)
    used = np.zeros_like(air)
    charge = _air_and_burned(th, air.ndim)
    for k in range(N_SUB):
        fuel = np.minimum(fuel_kg * _overlap(angles[k], angles[k + 1], soi, soi + burn) / burn, air / afr)
        air1, burned1 = air - afr * fuel, burned + (1.0 + afr) * fuel
        mass = air1 + burned1
        dv = vol[k + 1] - vol[k]
        r0, _, u_start = charge(air, burned, temp)
        p0 = (air + burned) * r0 * temp / vol[k]
        u0 = u_start + fuel * heat
        t1 = temp
        for _ in range(ITERATIONS):   # the energy balance with the pressure at both ends (trapezoidal p dV)
            r1, cv, u1 = charge(air1, burned1, t1)
            target = u0 - 0.5 * (p0 + mass * r1 * t1 / vol[k + 1]) * dv
            t1 = t1 + (target - u1) / (mass * cv)
        air, burned, temp, used = air1, burned1, t1, used + fuel
    unburnt = np.maximum(fuel_kg - used, 0.0)
    return air + burned + unburnt, temp, burned, unburnt


_memo: collections.OrderedDict = collections.OrderedDict()
_memo_lock = threading.Lock()


def remembered_charge(params: PlantParams, local, p_trap, t_trap, fuel_kg):
    """`sealed_charge`, its result kept for the REMEMBERED most recent distinct arguments:
    the same bits (a pure function of the engine's numbers it reads and the conditions),
    read-only arrays. The running start's numpy loop was a third of a warm batch's set-up,
    paid again by every call with the same starts (docs/performance.md)."""
    th = host_thermo(params)
    numbers = tuple(float(np.asarray(getattr(params, k))) for k in GEOMETRY + ("trap_angle", "soi_angle"))
    numbers += (float(np.asarray(params.comb.afr[0])), float(np.asarray(params.lhvs[0])))
    args = [np.asarray(x, np.float64) for x in (local, p_trap, t_trap, fuel_kg)]
    key = (numbers, tuple(x.tobytes() for x in jax.tree_util.tree_leaves(th)),
           tuple((x.shape, x.tobytes()) for x in args))
    with _memo_lock:
        hit = _memo.get(key)
        if hit is not None:
            _memo.move_to_end(key)
            return hit
    out = sealed_charge(params, *args)
    for x in out:
        x.setflags(write=False)
    with _memo_lock:
        _memo[key] = out
        while len(_memo) > REMEMBERED:
            _memo.popitem(last=False)
    return out
