"""Running a campaign into a results directory, resuming it, sharding it, merging shards
and re-judging it (`enginesim run`, `judge`, `merge`).

The campaign's scenarios (or the K-th of N shards of them) run in batches of one engine,
sorted by duration so a batch's scenarios end together. Each batch is written on its own,
atomically: its timeseries parts under `timeseries/part-<batch>-*.parquet` and its tables
under `batches/<batch>/`, `done.json` last. The batch name is a hash of its content, so a
re-run replaces, never duplicates. `--resume` keeps the finished batches, drops what a
killed batch left and runs only the missing scenarios; since a scenario's results do not
depend on its batch (bit for bit), a resumed run equals an uninterrupted one. The top-level
tables, `verdicts.parquet`, `junit.xml` and `manifest.json` (last) are written once every
batch is done.
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import fnmatch
import functools
import hashlib
import json
import os
import math
import shutil
import time
import traceback
import uuid
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd

from ..ecs import controllers as ctl
from .. import limits
from .campaign import Campaign, CampaignError, Entry, load_campaign, parse_campaign
from ..catalog import load_engine
from ..ecs.protocol import ControllerCrash, is_fusable
from .requirements import FAILING, judge, shown_verdicts
from ..sim.resultfiles import (RunError, existing_parent, git_revision, read_json, read_parquet, write_atomic,
                               write_parquet)
from ..sim.results import Failure, empty_frame, manifest_common, scenario_row
from ..sim.scenario import BatchShape
from ..sim.schema import EMPTY_COLUMNS, TABLES
from ..jaxmode import entry

LOCK = ".enginesim.lock"        # held by the process writing a results directory
DEFAULT_BATCH = 128


@dataclass(frozen=True)
class Outcome:
    """What a run, judge or merge ended with: the directory and its exit code (docs/design.md:
    0 all requirements pass, 1 some fail, 3 a simulation error)."""
    path: Path
    code: int
    scenarios: pd.DataFrame
    verdicts: pd.DataFrame
    vacuous: tuple = ()          # requirements that judged nothing (every verdict skipped)
    partial: bool = False        # a shard or an --only replay: skipping everything is no failure


def parse_shard(text: str) -> tuple[int, int]:
    try:
        k, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise RunError(f"--shard: expected K/N such as 2/4, got {text!r}") from None
    if not 1 <= k <= n:
        raise RunError(f"--shard: need 1 <= K <= N, got {text!r}")
    return k, n


def shard_entries(entries, shard) -> list[Entry]:
    """The K-th of N slices, deterministic: every N-th scenario in campaign order."""
    if shard is None:
        return list(entries)
    k, n = shard
    return [e for i, e in enumerate(entries) if i % n == k - 1]


def scenario_hash(entry: Entry, spec) -> str:
    """A scenario's identity: its full definition and its engine file."""
    return hashlib.sha256(f"{spec.digest()}|{entry.scenario!r}".encode()).hexdigest()[:16]


def _batches(entries, size):
    """Per engine, sorted by duration (stable), cut into equal batches of at most `size`."""
    out = []
    for engine in dict.fromkeys(e.engine for e in entries):
        group = sorted((e for e in entries if e.engine == engine), key=lambda e: e.scenario.duration_s)
        n = -(-len(group) // size)
        per = -(-len(group) // n)
        out += [group[i:i + per] for i in range(0, len(group), per)]
    return out


def _batch_key(campaign, batch, specs) -> str:
    h = hashlib.sha256(campaign.digest.encode())
    for e in batch:
        h.update(scenario_hash(e, specs[e.engine]).encode())
    return h.hexdigest()[:16]


def _fault_spec(sc) -> str:
    return json.dumps([{"kind": type(f).__name__, **{k: (None if isinstance(v, float) and math.isinf(v) else v)
                                                       for k, v in vars(f).items()}} for f in sc.faults])


class _Progress:
    """A bar over simulated scenario-seconds: scenarios and batches done, simulated s per
    s, time left. It reads "compiling" until the first chunk of records is in (the first
    program compiles for seconds before any), and its final line is drawn once, when it
    closes."""

    def __init__(self, total_s, n, enabled, batches=0):
        self.bar, self.batches, self.batches_done = None, batches, 0
        self.n, self.done, self.base, self.last = n, 0, 0.0, 0.0
        if enabled:
            from tqdm.auto import tqdm
            self.bar = tqdm(total=total_s, unit="sim-s", unit_scale=True, dynamic_ncols=True,
                            bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim-s [{elapsed}<{remaining}, "
                                       "{rate_fmt}{postfix}]", postfix="compiling")

    def _to(self, value):
        """Advance the bar to `value` sim-s: drawn now, except at the end, which `close` draws."""
        if value >= self.bar.total * (1 - 1e-9):
            self.bar.n = self.bar.total
        else:
            self.bar.update(value - self.last)
        self.last = value

    def _postfix(self) -> str:
        return f"scenarios {self.done}/{self.n}, batches {self.batches_done}/{self.batches}"

    def batch(self, sim_s):
        def update(frac):
            if self.bar is not None:
                if self.bar.postfix == "compiling":
                    self.bar.set_postfix_str(self._postfix(), refresh=False)
                self._to(self.base + frac * sim_s)
        return update

    def finished(self, n, sim_s):
        self.done += n
        self.base += sim_s
        self.batches_done += 1
        if self.bar is not None:
            self.bar.set_postfix_str(self._postfix(), refresh=False)
            self._to(self.base)

    def close(self):
        if self.bar is not None:
            self.bar.close()


@dataclass(frozen=True)
class UnderTest:
    """The ECS under test of a run, loaded: its spec, one controller per engine, the mode it
    runs in, its identity for the manifest and what it declared (`sim.Probe.names`)."""
    spec: ctl.ControllerSpec
    controllers: dict
    mode: str
    identity: dict
    names: dict
    overridden: bool = False


def load_under_test(campaign: Campaign, specs: dict, *, mode=None, controller=None, settings=()) -> UnderTest:
    """Build the campaign's controller (or the command line's: `controller`, `settings`
    pairs) for every engine, resolve the mode (auto: fused for a fusable controller, host
    for any other), try it once and check the requirements' names against what it
    declares. Every problem is one line (ControllerError, RunError, CampaignError)."""
    from ..sim import event_codes, probe_controller, signal_names
    from .requirements import DERIVED_CYCLE_SIGNALS
    s = campaign.settings
    cs = campaign.controller.overridden(controller, settings)
    built = {k: ctl.build(cs, spec, dt_s=s.dt_s, ecs_period_s=s.ecs_period_s, dtype=s.dtype)
             for k, spec in specs.items()}
    fusable = all(is_fusable(c) for c in built.values())
    mode = mode or s.mode
    if mode == "auto":
        mode = "fused" if fusable else "host"
    if mode == "fused" and not fusable:
        raise RunError(f"{campaign.source}: mode fused: {cs.describe()} is not declared pure JAX (fusable = True); "
                       f"run it in host mode, or leave the mode at auto")
    signals, events, names = set(DERIVED_CYCLE_SIGNALS), set(), {}
    for k, spec in specs.items():
        probe = probe_controller(built[k], spec, dt_s=s.dt_s, ecs_period_s=s.ecs_period_s, dtype=s.dtype, mode=mode)
        signals |= set(signal_names(spec, dt_s=s.dt_s, ecs_period_s=s.ecs_period_s, status=probe.status))
        events |= set(event_codes(spec, alarm_names=probe.alarm_names))
        names = probe.names()
    campaign.check_names(signals, events)
    first = next(iter(built.values())) if built else None
    return UnderTest(spec=cs, controllers=built, mode=mode, identity=ctl.identity(cs, first), names=names,
                     overridden=cs != campaign.controller)


@entry
def run_campaign(campaign: Campaign | str | Path, out, *, shard=None, resume=False, mode=None, devices=None,
                 only=(), batch=DEFAULT_BATCH, progress=False, on_batch=None, client=None, controller=None,
                 controller_settings=(), force=False) -> Outcome:
    """Run (the selected part of) a campaign into `out`. `controller`, `controller_settings`:
    the command line's --controller ENTRY (or FMU path) and --controller-setting pairs,
    over the campaign's `[controller]`. `force`: run a campaign beyond the limits of
    `limits` (scenarios, steps, results size). `on_batch(key)` is called after each batch
    is written (tests use it to interrupt a run). `client`: a Dask distributed Client; each
    batch then runs as a task on its workers, which build the controller themselves and
    write into `out` (a path every worker can reach), and this process writes the tables,
    verdicts, JUnit and manifest once every batch is in. Same results as one machine's.
    Every check of the input comes first: a problem is one RunError (or CampaignError,
    ControllerError) line with nothing written."""
    if not isinstance(campaign, Campaign):
        campaign = load_campaign(campaign)
    out = Path(out).absolute()          # a worker's working directory is not ours
    check_out(out, resume)
    entries = shard_entries(campaign.entries, shard)
    if only:
        entries = [e for e in entries if any(fnmatch.fnmatchcase(e.scenario.name, p) for p in only)]
        if not entries:
            raise RunError(f"--only: {', '.join(only)} selects no scenario of {campaign.source}")
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise RunError(f"--batch: expected a positive integer, got {batch!r}")
    if client is None:
        from ..execution.devices import pick_devices
        try:
            pick_devices(devices)
        except ValueError as e:
            raise RunError(f"--devices: {e}") from None
    specs = {k: load_engine(k) for k in dict.fromkeys(e.engine for e in entries)}
    check_work(campaign, entries, specs, out, force)
    if client is not None:
        _check_workers(client, out)
    under = load_under_test(campaign, specs, mode=mode, controller=controller, settings=controller_settings)
    run_info = {"campaign": campaign.name, "campaign_hash": campaign.digest, "shard": list(shard) if shard else None,
                "only": list(only), "mode": under.mode, "dtype": campaign.settings.dtype,
                "engine_files": {k: v.digest() for k, v in specs.items()}, "package": package_identity(),
                "jax": jax_identity(), "controller": under.identity,
                "controller_args": under.spec.cli_args() if under.overridden else []}
    with locked(out):
        try:
            _prepare(out, run_info, resume, campaign)
            done = _done_batches(out)
            finished = {n for d in done.values() for n in d["scenarios"]}
            todo = [e for e in entries if e.scenario.name not in finished]
            # one compiled program per engine: every batch padded to the same shape
            groups = _batches(todo, batch)
            shapes = {}
            for k, spec in specs.items():
                rows = max((len(g) for g in groups if g[0].engine == k), default=1)
                shapes[k] = BatchShape(rows=rows).fit(spec, [e.scenario for e in entries if e.engine == k])
            bar = _Progress(sum(e.scenario.duration_s for e in todo), len(todo), progress, batches=len(groups))
            started = datetime.now(timezone.utc).isoformat()
            try:
                if client is not None:
                    _run_on_cluster(client, campaign, out, groups, specs, shapes, under, devices, bar, on_batch)
                else:
                    for group in groups:
                        key = _batch_key(campaign, group, specs)
                        engine = group[0].engine
                        _run_batch(campaign, out, key, group, specs[engine], shapes[engine], under.mode, devices,
                                   bar.batch(sum(e.scenario.duration_s for e in group)), under.controllers[engine])
                        bar.finished(len(group), sum(e.scenario.duration_s for e in group))
                        if on_batch is not None:
                            on_batch(key)
            finally:
                bar.close()
            return finalize(out, campaign, entries, run_info | {"started": started, "controller_names": under.names},
                            lock=False)
        except OSError as e:
            raise write_failure(e, out, campaign, entries, specs) from None


def check_out(out: Path, resume: bool) -> None:
    """A results directory that can be written: not a file, not under a file, writable
    (RunError, one line, before anything is written)."""
    if out.exists() and not out.is_dir():
        raise RunError(f"{out}: is a file, not a directory; choose a directory for the results")
    up = existing_parent(out)
    if not up.is_dir():
        raise RunError(f"{out}: lies under {up}, a file; choose a directory for the results")
    if not os.access(up, os.W_OK | os.X_OK):
        raise RunError(f"{out}: {up} is not writable")
    if resume and not (out / "run.json").is_file():
        raise RunError(f"{out}: nothing to resume (no run.json); run without --resume")


def check_work(campaign: Campaign, entries, specs, out: Path, force: bool) -> None:
    """The run's size against the limits (`limits`): scenarios, scenario-steps and the
    results' size need `force` beyond them; results larger than the free disk space are
    refused (with `force` too: they could not be written)."""
    n = len(entries)
    steps = sum(e.scenario.duration_s for e in entries) / campaign.settings.dt_s
    size = _results_bytes(campaign, entries, specs)
    over = [what for what, big in ((f"{n:,} scenarios (limit {limits.MAX_SCENARIOS:,})", n > limits.MAX_SCENARIOS),
                                   (f"{steps:.3g} scenario-steps (limit {limits.MAX_STEPS:.3g})", steps > limits.MAX_STEPS),
                                   (f"about {size / 1e9:.3g} GB of results (limit {limits.MAX_OUTPUT_BYTES / 1e9:.3g} GB)",
                                    size > limits.MAX_OUTPUT_BYTES)) if big]
    if over and not force:
        raise RunError(f"{campaign.source}: {'; '.join(over)}: pass --force to run it anyway "
                       f"(limits: docs/campaign-format.md)")
    free = shutil.disk_usage(existing_parent(out)).free
    if size > free:
        raise RunError(f"{out}: the results need about {size / 1e6:,.0f} MB, {free / 1e6:,.0f} MB are free")


def _results_bytes(campaign: Campaign, entries, specs) -> float:
    """`limits.output_bytes` summed over the entries, each with its engine's columns."""
    hz = campaign.settings.record_hz
    return sum(limits.output_bytes(1, e.scenario.duration_s, hz, 16 + 5 * specs[e.engine].n_cyl, specs[e.engine].n_cyl,
                                   specs[e.engine].engine.rated_speed_rpm) for e in entries)


def _cannot_write(e: OSError) -> bool:
    return e.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS) or "No space left" in str(e)


def write_failure(e: OSError, out: Path, campaign, entries, specs) -> Exception:
    """A write that failed (disk full, a file system gone read-only) as one RunError line
    naming the path and the space needed; any other OSError as it is."""
    if not _cannot_write(e):
        return e
    full = e.errno != errno.EROFS
    path = e.filename or out
    free = shutil.disk_usage(existing_parent(out)).free
    size = _results_bytes(campaign, entries, specs)
    why = "no space left on the device" if full else "the file system is read-only"
    return RunError(f"{path}: cannot write the results ({why}; {free / 1e6:,.1f} MB free, the run needs about "
                    f"{size / 1e6:,.1f} MB): free space, then run again with --resume")


def package_identity() -> dict:
    """enginesim's version, git revision and a sha256 over its source (the version string
    changes only with releases)."""
    from .. import __version__
    return {"version": __version__, "git_revision": git_revision(), "sha256": _package_digest()}


@functools.lru_cache(maxsize=1)
def _package_digest() -> str:
    return ctl.tree_digest(Path(__file__).parent)


def jax_identity() -> dict:
    """The JAX backend and versions a run used (the device count may differ on resume:
    it does not change results)."""
    import jax
    import jaxlib
    return {"backend": jax.default_backend(), "jax": jax.__version__, "jaxlib": jaxlib.__version__}


@contextlib.contextmanager
def locked(out: Path):
    """The results directory held by this process: a second writer (run, resume, merge,
    judge) gets one line and exit 2, not a race. The directory is made here."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / LOCK
    fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.read(fd, 64).decode(errors="replace").strip() or "?"
            raise RunError(f"{out}: another enginesim process (pid {other}) is writing it; wait for it to end, "
                           f"or choose another directory") from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        try:
            yield
        finally:
            path.unlink(missing_ok=True)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def _check_workers(client, out: Path) -> None:
    """Every Dask worker sees and can write the results directory's nearest existing
    folder (a shared file system), or one RunError line."""
    up = existing_parent(out)
    try:
        seen = client.run(lambda p: os.path.isdir(p) and os.access(p, os.W_OK), str(up))
    except Exception as e:  # noqa: BLE001 - the cluster's own error, in one line
        raise RunError(f"--scheduler: cannot ask the workers about {up}: {e}") from None
    blind = sorted(w for w, ok in seen.items() if not ok)
    if blind:
        raise RunError(f"{out}: {len(blind)} of {len(seen)} workers cannot write {up} ({blind[0]}, ...): the "
                       f"results directory must be on a file system every worker shares")


def _prepare(out: Path, run_info, resume, campaign):
    """A new directory, or (resume) one of the same campaign and shard; stale parts of a
    killed batch removed."""
    marker = out / "run.json"
    if resume:              # (check_out has made sure there is a run.json)
        old = read_json(marker)
        for k, what in (("campaign_hash", "the campaign file"), ("shard", "the shard"), ("only", "--only"),
                        ("mode", "the mode"), ("dtype", "the dtype"), ("engine_files", "an engine file"),
                        ("jax", "the JAX backend or version")):
            if old.get(k) != run_info[k]:
                raise RunError(f"{out}: --resume: {what} differs from the interrupted run's "
                               f"({_short(old.get(k))} there, {_short(run_info[k])} now)")
        if (old.get("package") or {}).get("sha256") != run_info["package"]["sha256"]:
            raise RunError(f"{out}: --resume: enginesim's source differs from the interrupted run's (git "
                           f"{_short((old.get('package') or {}).get('git_revision'))} there, "
                           f"{_short(run_info['package']['git_revision'])} now)")
        if not ctl.same_controller(old.get("controller"), run_info["controller"]):
            raise RunError(f"{out}: --resume: the controller differs from the interrupted run's "
                           f"({'; '.join(ctl.differences(old.get('controller'), run_info['controller']))})")
    elif out.exists() and any(p.name != LOCK for p in out.iterdir()):
        raise RunError(f"{out}: not empty; pass --resume to finish an interrupted run, or choose a new directory")
    (out / "timeseries").mkdir(parents=True, exist_ok=True)
    (out / "batches").mkdir(exist_ok=True)
    write_atomic(marker, json.dumps(run_info, indent=2).encode())
    write_atomic(out / "campaign.toml", campaign.text.encode())
    (out / "manifest.json").unlink(missing_ok=True)
    # a batch lost to the infrastructure (a killed worker) is run again, as a killed one is
    done = {k: v for k, v in _done_batches(out).items() if not v.get("retry")}
    for d in (out / "batches").iterdir():
        if d.name not in done:
            shutil.rmtree(d)
    for p in (out / "timeseries").glob("*.parquet"):
        if p.name.split("-")[1] not in done:
            p.unlink()
    # what a write cut short left (a full disk, a kill): the temporary files of atomic writes
    for p in list(out.glob(".*.tmp-*")) + list(out.glob("*/.*.tmp-*")) + list(out.glob("batches/*/.*.tmp-*")):
        p.unlink(missing_ok=True)


def _short(v) -> str:
    text = json.dumps(v) if isinstance(v, (dict, list)) else repr(v)
    return text if len(text) <= 80 else text[:77] + "..."


def _done_batches(out: Path) -> dict:
    done = {}
    for f in sorted((out / "batches").glob("*/done.json")):
        done[f.parent.name] = read_json(f)
    return done


def _clear_parts(out: Path, key: str) -> None:
    """A batch run again (resumed, or re-run on another worker after one died) replaces its
    timeseries parts: they are named after the batch's content, so none is left twice."""
    for part in (out / "timeseries").glob(f"part-{key}-*.parquet"):
        part.unlink(missing_ok=True)


def _run_batch(campaign, out, key, group, spec, shape, mode, devices, progress, controller):
    from ..sim import simulate
    s = campaign.settings
    scenarios = [e.scenario for e in group]
    kw = dict(dt_s=s.dt_s, ecs_period_s=s.ecs_period_s, record_hz=s.record_hz, mode=mode, devices=devices,
              dtype=s.dtype, shape=shape, controller=controller)
    d = out / "batches" / key
    d.mkdir(parents=True, exist_ok=True)
    _clear_parts(out, key)
    t0 = time.perf_counter()
    try:
        res = simulate(spec, scenarios, out=out, out_part=f"part-{key}", progress=progress, **kw)
        tables = {name: res.table(name) for name in TABLES}
        errors = {}
    except ControllerCrash as e:   # the controller's process died: the whole batch is its error
        _clear_parts(out, key)
        detail = str(e)
        tables = {"scenarios": pd.DataFrame([_error_row(sc, detail, "controller") for sc in scenarios]),
                  **{n: pd.DataFrame() for n in TABLES if n != "scenarios"}}
        errors = {sc.name: detail for sc in scenarios}
    except OSError as e:
        if _cannot_write(e):        # a full disk is the run's problem, not a scenario's
            raise
        tables, errors = _one_by_one(spec, scenarios, out, key, kw)
    except Exception:   # a crash is reported per scenario; one at a time finds the culprits
        tables, errors = _one_by_one(spec, scenarios, out, key, kw)
    wall = time.perf_counter() - t0
    sc = tables["scenarios"]
    by_name = {e.scenario.name: e for e in group}
    sc["engine"] = [spec.name for _ in range(len(sc))]
    sc["engine_hash"] = spec.digest()
    sc["scenario_hash"] = [scenario_hash(by_name[n], spec) for n in sc.scenario]
    sc["faults"] = [_fault_spec(by_name[n].scenario) for n in sc.scenario]
    sc["batch"] = key
    sc["batch_size"] = len(group)
    sc["wall_s"] = wall
    for name, err in errors.items():
        sc.loc[sc.scenario == name, ["status", "failed_detail"]] = ["error", err]
    for name in TABLES:
        write_parquet(sc if name == "scenarios" else tables[name], d / f"{name}.parquet")
    write_atomic(d / "done.json", json.dumps({"scenarios": [e.scenario.name for e in group], "wall_s": wall,
                                               "engine": spec.name}).encode())


def _error_row(sc, detail: str, stage: str = "crash") -> dict:
    return scenario_row(sc, Failure(0.0, stage, detail, status="error"))


def _one_by_one(spec, scenarios, out, key, kw):
    from ..sim import simulate
    parts, errors = {n: [] for n in TABLES}, {}
    for i, sc in enumerate(scenarios):
        try:
            res = simulate(spec, [sc], out=out, out_part=f"part-{key}-{i:04d}", **kw)
            for n in TABLES:
                parts[n].append(res.table(n))
        except Exception as e:   # noqa: BLE001 - reported as the scenario's error
            last = traceback.format_exception_only(e)[-1].strip()
            errors[sc.name] = last
            parts["scenarios"].append(pd.DataFrame([_error_row(sc, last)]))
    tables = {n: pd.concat(v, ignore_index=True) if v else pd.DataFrame() for n, v in parts.items()}
    return tables, errors


# ------------------------------------------------------------------------------ on a cluster

@entry
def _cluster_task(campaign, out, key, group, spec, shape, mode, devices, cs) -> str:
    """One shard (a compiled batch) on a Dask worker: build the controller from its spec
    (an entry's package must be installed on the workers, and a module beside the
    campaign file or an FMU lie on the shared path), simulate on the worker's local
    devices and write the outputs straight into the shared results directory. The
    controller and the jitted programs stay in the worker process, so later shards of the
    same shape reuse them."""
    from ..execution.devices import enable_compilation_cache
    enable_compilation_cache()
    s = campaign.settings
    controller = ctl.build(cs, spec, dt_s=s.dt_s, ecs_period_s=s.ecs_period_s, dtype=s.dtype)
    _run_batch(campaign, Path(out), key, group, spec, shape, mode, devices, None, controller)
    return key


def _run_on_cluster(client, campaign, out, groups, specs, shapes, under, devices, bar, on_batch):
    """Every batch as a Dask task keyed by its content hash. A worker that dies has its
    tasks re-run elsewhere by the scheduler; a batch whose task fails (an exception, or
    workers killed more often than the scheduler allows) is written as errors for its
    scenarios, and the rest goes on."""
    from distributed import as_completed
    # a task key of this run's own: a resume in the same client must not meet the task a
    # batch failed with last time (the scheduler may still hold it)
    token = uuid.uuid4().hex[:8]
    futures = {}
    for group in groups:
        key = _batch_key(campaign, group, specs)
        spec = specs[group[0].engine]
        f = client.submit(_cluster_task, campaign, str(out), key, group, spec, shapes[group[0].engine], under.mode,
                          devices, under.spec, key=f"enginesim-batch-{key}-{token}", pure=False)
        futures[f] = (key, group, spec)
    for f in as_completed(list(futures)):
        key, group, spec = futures[f]
        try:
            f.result()
        except Exception as e:   # noqa: BLE001 - the shard's scenarios are reported as errors
            # lost to the cluster, not to its scenarios: --resume runs it again
            retry = isinstance(e, _infrastructure_errors())
            _error_batch(out, key, group, spec, traceback.format_exception_only(e)[-1].strip(), retry=retry)
        bar.finished(len(group), sum(e.scenario.duration_s for e in group))
        if on_batch is not None:
            on_batch(key)


def _infrastructure_errors() -> tuple:
    """What a batch on a cluster can die of without a fault of its own: its workers killed
    more often than the scheduler allows, a lost connection, a cancelled task."""
    import concurrent.futures

    from distributed import KilledWorker
    from distributed.comm import CommClosedError
    return KilledWorker, CommClosedError, concurrent.futures.CancelledError, TimeoutError


def _error_batch(out: Path, key, group, spec, detail: str, retry: bool = False) -> None:
    d = out / "batches" / key
    d.mkdir(parents=True, exist_ok=True)
    _clear_parts(out, key)
    sc = pd.DataFrame([_error_row(e.scenario, detail, "cluster") for e in group])
    sc["engine"], sc["engine_hash"] = spec.name, spec.digest()
    sc["scenario_hash"] = [scenario_hash(e, spec) for e in group]
    sc["faults"] = [_fault_spec(e.scenario) for e in group]
    sc["batch"], sc["batch_size"], sc["wall_s"] = key, len(group), 0.0
    for name in TABLES:
        write_parquet(sc if name == "scenarios" else pd.DataFrame(), d / f"{name}.parquet")
    write_atomic(d / "done.json", json.dumps({"scenarios": [e.scenario.name for e in group], "wall_s": 0.0,
                                               "engine": spec.name, "error": detail, "retry": retry}).encode())


# ------------------------------------------------------------------------------ finishing

def _concat(frames, order, columns=(), column="scenario"):
    frames = [f for f in frames if len(f)]
    if not frames:
        return empty_frame(columns)
    df = pd.concat(frames, ignore_index=True)
    rank = {n: i for i, n in enumerate(order)}
    return (df.assign(_o=df[column].map(rank)).sort_values(["_o"] + (["t_s"] if "t_s" in df else []), kind="stable")
            .drop(columns="_o").reset_index(drop=True))


def finalize(out: Path, campaign: Campaign, entries, run_info, lock: bool = True) -> Outcome:
    """Join the batches into the top-level tables, judge, write JUnit and the manifest.
    `lock`: take the results directory's lock (a caller that holds it passes False)."""
    if lock:
        with locked(out):
            return finalize(out, campaign, entries, run_info, lock=False)
    done = _done_batches(out)
    names = [e.scenario.name for e in entries]
    have = {n for d in done.values() for n in d["scenarios"]}
    missing = [n for n in names if n not in have]
    if missing:
        raise RunError(f"{out}: {len(missing)} scenarios not run ({missing[0]}, ...); use --resume")
    for name in TABLES:
        frames = [read_parquet(out / "batches" / k / f"{name}.parquet") for k in done]
        write_parquet(_concat(frames, names, EMPTY_COLUMNS[name]), out / f"{name}.parquet")
    manifest = _manifest(campaign, entries, run_info, done)
    return judge_dir(out, campaign, manifest=manifest, lock=False)


def _manifest(campaign, entries, run_info, done) -> dict:
    s = campaign.settings
    specs = {k: load_engine(k) for k in dict.fromkeys(e.engine for e in entries)}
    return {**manifest_common(s.dt_s, [e.scenario for e in entries]), "campaign": campaign.name,
            "campaign_file": _absolute(campaign.source), "campaign_hash": campaign.digest,
            "engines": {v.name: v.digest() for v in specs.values()},
            "engine_hash": next(iter(specs.values())).digest() if specs else None,
            "ecs_period_s": s.ecs_period_s, "record_hz": s.record_hz, "dtype": s.dtype, **run_info,
            "ended": datetime.now(timezone.utc).isoformat(),
            "batches": {k: {"scenarios": len(v["scenarios"]), "wall_s": v["wall_s"]} for k, v in done.items()},
            "wall_s": sum(v["wall_s"] for v in done.values())}


def _absolute(source: str) -> str:
    """A campaign's source as an absolute path where it names a file (a replay command and
    `judge` work from any directory), else as it is (a campaign parsed from a string)."""
    p = Path(source)
    return str(p.resolve()) if p.is_file() else source


def judge_dir(out, campaign: Campaign | None = None, *, manifest=None, lock: bool = True) -> Outcome:
    """Judge a results directory against the campaign's requirements (by default the
    campaign.toml stored in it) and write verdicts.parquet, junit.xml, manifest.json.
    A full run (no shard, no --only; or a merge of every shard) in which a requirement
    judged nothing (every verdict skipped) exits 1: a green night must have checked
    something. `lock`: take the directory's lock (a caller that holds it passes False)."""
    out = Path(out)
    if manifest is None and not (out / "manifest.json").is_file():
        raise RunError(f"{out}: not a complete results directory (no manifest.json)")
    if lock:
        with locked(out):
            return judge_dir(out, campaign, manifest=manifest, lock=False)
    from .junit import write_junit
    from ..sim.resultfiles import read_timeseries
    if manifest is None:
        manifest = read_json(out / "manifest.json")
    if campaign is None:
        src = out / "campaign.toml"
        if not src.is_file():
            raise RunError(f"{out}: no campaign.toml; pass --campaign FILE")
        campaign = parse_campaign(src.read_text(), source=str(src), base=Path(manifest.get("campaign_file", src)).parent)
    scenarios = read_parquet(out / "scenarios.parquet")
    ts = read_timeseries(out / "timeseries", list(scenarios.scenario)) if any((out / "timeseries").glob("*.parquet")) \
        else pd.DataFrame(columns=["scenario", "t_s"])
    cycles = read_parquet(out / "cycles.parquet")
    if campaign.unchecked:
        # requirements for a controller loaded at run time: against what was stored
        from ..sim import event_codes
        from .requirements import DERIVED_CYCLE_SIGNALS
        names = manifest.get("controller_names") or {}
        signals = set(ts.columns) | set(cycles.columns) | set(DERIVED_CYCLE_SIGNALS)
        events = set(event_codes(None, alarm_names=tuple(names.get("alarm_names", ()))))
        campaign.check_names(signals - {"scenario", "t_s", "cycle"}, events)
    verdicts = judge(campaign.requirements, scenarios, ts, cycles, read_parquet(out / "events.parquet"))
    write_parquet(verdicts, out / "verdicts.parquet")
    write_junit(out / "junit.xml", campaign, scenarios, verdicts, manifest)
    code = exit_code(scenarios, verdicts)
    judged = set(verdicts.requirement[verdicts.verdict != "skipped"]) if len(verdicts) else set()
    vacuous = [r.name for r in campaign.requirements if r.name not in judged]
    partial = bool(manifest.get("shard") or manifest.get("only")
                   or (manifest.get("of") and len(manifest.get("shards", ())) < manifest["of"]))
    if vacuous and not partial and code == 0:
        code = 1
    counts = verdicts.verdict.value_counts().to_dict() if len(verdicts) else {}
    manifest = {**manifest, "requirements": [r.name for r in campaign.requirements],
                "verdicts": {k: int(v) for k, v in counts.items()}, "vacuous": vacuous,
                "status": {k: int(v) for k, v in scenarios.status.value_counts().items()}, "exit_code": code}
    write_atomic(out / "manifest.json", json.dumps(manifest, indent=2, default=str).encode())
    return Outcome(path=out, code=code, scenarios=scenarios, verdicts=verdicts, vacuous=tuple(vacuous),
                   partial=partial)


def exit_code(scenarios, verdicts) -> int:
    if (scenarios.status != "ok").any():
        return 3
    if len(verdicts) and verdicts.verdict.isin(FAILING).any():
        return 1
    return 0


def merge(out, shards) -> Outcome:
    """Join shard directories of one campaign into `out` (which must not exist or be empty)."""
    out = Path(out)
    manifests = []
    for d in map(Path, shards):
        m = d / "manifest.json"
        if not m.is_file():
            raise RunError(f"{d}: not a complete results directory (no manifest.json)")
        manifests.append(read_json(m))
    hashes = {m["campaign_hash"] for m in manifests}
    if len(hashes) != 1:
        raise RunError(f"merge: the shards come from different campaign files ({len(hashes)} hashes)")
    for d, m in zip(shards[1:], manifests[1:]):
        if not ctl.same_controller(manifests[0].get("controller"), m.get("controller")):
            raise RunError(f"merge: {d} ran another controller than {shards[0]} "
                           f"({'; '.join(ctl.differences(manifests[0].get('controller'), m.get('controller')))})")
        if m.get("mode") != manifests[0].get("mode"):
            raise RunError(f"merge: {d} ran in {m.get('mode')} mode, {shards[0]} in {manifests[0].get('mode')} mode")
    shard_ids = [tuple(m["shard"]) if m.get("shard") else None for m in manifests]
    if None in shard_ids or len(set(shard_ids)) != len(shard_ids) or {n for _, n in shard_ids} != {shard_ids[0][1]}:
        raise RunError(f"merge: expected distinct shards K/N of one N, got {shard_ids}")
    check_out(out, False)
    if out.exists() and any(p.name != LOCK for p in out.iterdir()):
        raise RunError(f"{out}: not empty; merge into a new directory")
    with locked(out):
        return _merge(out, shards, manifests, shard_ids)


def _merge(out, shards, manifests, shard_ids) -> Outcome:
    if any(p.name != LOCK for p in out.iterdir()):          # another merge got here first
        raise RunError(f"{out}: not empty; merge into a new directory")
    src = Path(shards[0]) / "campaign.toml"
    campaign = parse_campaign(src.read_text(), source=manifests[0]["campaign_file"],
                              base=Path(manifests[0]["campaign_file"]).parent)
    n = shard_ids[0][1]
    present = {k for k, _ in shard_ids}
    entries = [e for i, e in enumerate(campaign.entries) if (i % n) + 1 in present]
    (out / "timeseries").mkdir(parents=True)
    (out / "batches").mkdir()
    for d in map(Path, shards):
        for b in (d / "batches").iterdir():
            if (b / "done.json").is_file():
                shutil.copytree(b, out / "batches" / b.name, dirs_exist_ok=True)
        for p in (d / "timeseries").glob("*.parquet"):
            shutil.copy2(p, out / "timeseries" / p.name)
    shutil.copy2(src, out / "campaign.toml")
    info = {"campaign": campaign.name, "campaign_hash": campaign.digest, "shard": None, "only": [],
            "mode": manifests[0].get("mode"), "controller": manifests[0].get("controller"),
            "controller_args": manifests[0].get("controller_args", []),
            "controller_names": manifests[0].get("controller_names", {}), "merged_from": [str(s) for s in shards],
            "shards": sorted(present), "of": n, "started": min(m.get("started", "") for m in manifests)}
    write_atomic(out / "run.json", json.dumps(info, indent=2).encode())
    return finalize(out, campaign, entries, info, lock=False)


def counts(verdicts: pd.DataFrame) -> pd.DataFrame:
    """Pass/fail/error/skipped counts per requirement, in requirement order; xfail and
    xpass columns too where a verdict is one."""
    if not len(verdicts):
        return pd.DataFrame(columns=["requirement", *shown_verdicts(())])
    cols = shown_verdicts(verdicts.verdict)
    t = (verdicts.groupby(["requirement", "verdict"], sort=False).size().unstack(fill_value=0)
         .reindex(columns=cols, fill_value=0))
    t = t.reindex(list(dict.fromkeys(verdicts.requirement)))
    return t.reset_index()


def worst(verdicts: pd.DataFrame, n=10) -> pd.DataFrame:
    """The n lowest finite margins (failures first)."""
    v = verdicts[np.isfinite(verdicts.margin.astype(float))]
    return v.sort_values("margin", kind="stable").head(n)


__all__ = ["run_campaign", "judge_dir", "merge", "finalize", "parse_shard", "shard_entries", "Outcome",
           "RunError", "CampaignError", "counts", "worst", "exit_code"]
