"""A minimal engine control system in plain NumPy, as a test engineer's own ECS would be:
written against enginesim's controller interface (`enginesim interface ENGINE`), installed
as a package of its own and named in a campaign by its factory, `simple_ecs:make`.

It starts the engine on start air, cuts the fuel above 115 % of rated speed (alarm
`overspeed`, until a stop order), governs the speed with a PI on `speed_a`, controls the
rail pressure with a PI on `rail_p_a`, and takes its injection and exhaust valve timing
from the engine file's nominal frame, the injection duration from the file's injector map.
It reads `speed_a` only and handles no redundancy: a drifting `speed_a` drives the engine
away from its setpoint (the example campaign's failing scenario)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from enginesim.interface import Interface

STOPPED, AIR, RUNNING = 0, 1, 2
MODE_NAMES = {STOPPED: "stopped", AIR: "air", RUNNING: "running"}


@dataclass
class State:
    """Per scenario (B,) arrays."""
    mode: np.ndarray
    setpoint_rpm: np.ndarray
    start: np.ndarray
    gov_i: np.ndarray           # fuel, fraction of rated
    rail_i: np.ndarray          # FCV %
    fuel: np.ndarray
    tripped: np.ndarray         # overspeed: fuel cut until a stop order


class SimpleECS:
    """init(engine, batch_size) and step(state, sensors, t_s) on NumPy arrays (host mode)."""

    fusable = False
    mode_names = MODE_NAMES
    alarm_names = ("overspeed",)

    def __init__(self, engine, ecs_period_s: float, kp: float = 4.0, ki: float = 1.0, rail_bar: float = 900.0,
                 rail_kp: float = 0.3, rail_ki: float = 1.5):
        self.iface = Interface(engine)
        self.period = ecs_period_s
        self.kp, self.ki, self.rail_bar, self.rail_kp, self.rail_ki = kp, ki, rail_bar, rail_kp, rail_ki
        e = engine.engine
        self.rated_rpm = e.rated_speed_rpm
        self.firing_rpm, self.air_cut_rpm = 0.10 * e.rated_speed_rpm, 0.22 * e.rated_speed_rpm
        # rated fuel per injector as a volume (cm3), and the injector map of the engine file
        self.rated_cm3 = (engine.rated_fuel_kg_per_cycle / engine.injectors.per_cylinder
                          / engine.fuel_rail.fuel_density_kg_per_m3 * 1e6)
        self.inj = engine.injectors
        self.n_cyl = engine.n_cyl

    def init(self, engine, batch_size: int) -> State:
        z = np.zeros(batch_size)
        return State(mode=np.zeros(batch_size, int), setpoint_rpm=np.full(batch_size, np.nan),
                     start=np.zeros(batch_size, bool), gov_i=z.copy(), rail_i=z + 50.0, fuel=z.copy(),
                     tripped=np.zeros(batch_size, bool))

    def duration_s(self, volume_cm3, rail_bar):
        """The command duration that injects volume_cm3 at rail_bar, on the engine file's
        map: times and volumes linear in pressure between the two measured curves."""
        i = self.inj
        w = np.clip((rail_bar - i.low_p_bar) / (i.high_p_bar - i.low_p_bar), 0.0, 1.0)[:, None]
        t = np.asarray(i.low_duration_ms) + w * (np.asarray(i.high_duration_ms) - np.asarray(i.low_duration_ms))
        v = np.asarray(i.low_volume_cm3) + w * (np.asarray(i.high_volume_cm3) - np.asarray(i.low_volume_cm3))
        vol = volume_cm3
        ballistic = t[:, 0] + vol / v[:, 1] * (t[:, 1] - t[:, 0])
        opened = t[:, 1] + (vol - v[:, 1]) * (t[:, 2] - t[:, 1]) / (v[:, 2] - v[:, 1])
        return np.where(vol <= 0.0, 0.0, np.where(vol <= v[:, 1], ballistic, opened)) / 1e3

    def step(self, s: State, sensors: dict, t_s):
        x = self.iface.read(sensors)
        bus = x["bus_ok"] > 0.5
        setpoint = np.where(bus & ~np.isnan(x["rcs_speed_setpoint_rpm"]), x["rcs_speed_setpoint_rpm"], s.setpoint_rpm)
        start = np.where(bus & ~np.isnan(x["rcs_start"]), x["rcs_start"] > 0.5, s.start)
        stop = bus & (x["rcs_stop"] > 0.5)
        speed, rail = x["speed_a"], x["rail_p_a"]
        # a warm engine (running when the ECS first looks) is taken over where it runs
        warm = (s.mode == STOPPED) & (speed > self.air_cut_rpm)
        mode = np.where(warm, RUNNING, s.mode)
        gov_i = np.where(warm, np.clip((speed / self.rated_rpm) ** 2, 0.0, 1.0), s.gov_i)
        setpoint = np.where(warm & np.isnan(setpoint), speed, setpoint)
        mode = np.where((mode == STOPPED) & start, AIR, mode)
        mode = np.where((mode == AIR) & (speed > self.air_cut_rpm), RUNNING, mode)
        mode = np.where(stop, STOPPED, mode)
        tripped = (s.tripped | (speed > 1.15 * self.rated_rpm)) & ~stop
        firing = (((mode == AIR) & (speed > self.firing_rpm)) | (mode == RUNNING)) & ~tripped
        # governor: a PI on speed_a, the fuel as a fraction of rated
        e = (np.nan_to_num(setpoint, nan=0.0) - speed) / self.rated_rpm
        limit = np.where(mode == AIR, 0.45, 1.1)
        fuel = np.where(firing, np.clip(gov_i + self.kp * e, 0.0, limit), 0.0)
        gov_i = np.where(firing, np.clip(gov_i + self.ki * e * self.period, 0.0, limit),
                         np.where(mode == AIR, 0.25, gov_i))
        # rail pressure: a PI on rail_p_a
        er = self.rail_bar - rail
        fcv = np.clip(s.rail_i + self.rail_kp * er, 0.0, 100.0)
        rail_i = np.clip(s.rail_i + self.rail_ki * er * self.period, 0.0, 100.0)
        dur = self.duration_s(fuel * self.rated_cm3, rail)
        commands = {}
        for c in range(1, self.n_cyl + 1):
            commands[f"sa_enable_{c}"] = (mode == AIR).astype(float)
            for k in range(1, self.inj.per_cylinder + 1):
                commands[f"inj_dur_{c}_{k}"] = dur
        for p in range(1, len([n for n in self.iface.command_names if n.startswith("fcv_pct_")]) + 1):
            commands[f"fcv_pct_{p}"] = fcv
        state = State(mode=mode, setpoint_rpm=setpoint, start=start & ~stop, gov_i=gov_i, rail_i=rail_i, fuel=fuel,
                      tripped=tripped)
        return state, commands

    def status(self, s: State) -> dict:
        return {"mode": s.mode.astype(np.int32), "alarms": s.tripped[:, None], "fuel_cmd_pct": 100.0 * s.fuel}


def make(engine, *, dt_s: float, ecs_period_s: float, dtype: str = "float32", **settings) -> SimpleECS:
    """The factory a campaign's `[controller] entry = "simple_ecs:make"` names; settings:
    kp, ki (governor), rail_bar, rail_kp, rail_ki (rail pressure)."""
    return SimpleECS(engine, ecs_period_s, **settings)
