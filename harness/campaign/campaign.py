"""``harness campaign``: draw a family's scenarios, run them on workers, and keep
every finished run: ``runs.csv`` gets one flushed row per run as it completes, so
an interrupted campaign resumes where it stopped (the same command again skips
the finished indices)."""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import sys
import time
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

import yaml

from harness.campaign.family import Drawn, draw_scenario, family_digest, load_family, nearest_spacing
from harness.campaign.impdraw import set_key
from harness.campaign.report import write_report
from harness.campaign.robustness import COMPONENTS
from harness.campaign.runner import OUTCOMES, Task, local_results, ray_results
from harness.config import ConfigError, StrictLoader
from harness.scenario import REPO, scenario_to_dict, with_control
from harness.trace import TRACE_COLUMNS, atomic_write

RUN_COLUMNS = ["index", "scenario", "scenario_seed", "outcome", "reason", "obstacles", "nearest_spacing_m",
               "spacing_over_2dplus", "final_error_px", "min_clearance_m", "mu_oa_max", "mu_ob_max", "episodes",
               "steps", "sim_time_s", "wall_time_s", "tick_ms", "harness_ms", "attempts",
               "robustness", *COMPONENTS]
# a runs.csv without the timing or the robustness columns (an older campaign's): still
# read (by compare, against a campaign with them), with those cells empty
_BEFORE_ROBUSTNESS = RUN_COLUMNS[:RUN_COLUMNS.index("robustness")]
_BEFORE_TIMING = [c for c in _BEFORE_ROBUSTNESS if c not in ("tick_ms", "harness_ms")]
MAX_DRAWS_PER_RUN = 50          # --in-scope N draws at most 50·N scenarios


class CampaignError(ConfigError):
    """A campaign that cannot start (its folder holds another campaign)."""


@dataclass(frozen=True)
class Spec:
    """What the outcomes depend on: the family, the seed and the backend."""

    family_path: str
    seed: int = 0
    n: int | None = 100
    in_scope: int | None = None
    driver: str | None = None
    sensors: str | None = None
    control: tuple[str, ...] = ()       # ``--control KEY=VALUE``: controller.yaml keys for this campaign
    shadow_pass: str | None = None      # the EGL renderer's shadow-map pass (rendered pybullet runs; default auto)
    # (dotted key, value): ``control.KEY`` (as --control) or ``impairments.KEY`` set in every
    # scenario, over the family's draw; one level of a ``--sweep`` (harness.campaign.sweep)
    overrides: tuple[tuple[str, object], ...] = ()

    def validate(self) -> None:
        if self.seed < 0:
            raise ConfigError("harness campaign", "--seed", f"must be >= 0, got {self.seed}")
        if (self.n is None) == (self.in_scope is None):
            raise ConfigError("harness campaign", "--n", "give one of --n and --in-scope")
        for key, v in (("--n", self.n), ("--in-scope", self.in_scope)):
            if v is not None and v < 1:
                raise ConfigError("harness campaign", key, f"must be >= 1, got {v}")
        if self.shadow_pass is not None:
            from drivers.pybullet.shadow import MODES
            if self.shadow_pass not in MODES:
                raise ConfigError("harness campaign", "--shadow-pass",
                                  f"must be one of {', '.join(MODES)}, got {self.shadow_pass!r}")


def _num(x) -> str:
    if x is None:
        return ""
    if isinstance(x, float):
        return "" if not math.isfinite(x) else repr(round(x, 6))
    return str(x)


def _row(d: Drawn, res: dict, d_plus: float) -> dict:
    sc = d.scenario                                 # None for a rejected draw
    gap = nearest_spacing(sc) if sc is not None else math.inf
    row = {k: "" for k in RUN_COLUMNS}
    row.update({k: _num(res.get(k)) for k in RUN_COLUMNS if k in res})
    row.update(index=str(res["index"]), outcome=res["outcome"], reason=res.get("reason", ""),
               obstacles=str(len(sc.obstacles)) if sc is not None else "",
               nearest_spacing_m=_num(gap), spacing_over_2dplus=_num(gap / (2 * d_plus)),
               scenario=sc.name if sc is not None else "", scenario_seed=str(sc.seed) if sc is not None else "")
    if res["outcome"] == "error":
        row["reason"] = res["error"].strip().splitlines()[-1][:200]
    return row


def control_overrides(items: tuple[str, ...], where: str = "harness campaign") -> dict:
    """``KEY=VALUE`` pairs (the value read as YAML: ``clutter=paper``,
    ``barrier_gamma=3``) → {key: value}; the keys are checked with the rest of the
    controller's configuration."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(where, "--control", f"expects KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = yaml.load(value, Loader=StrictLoader) if value.strip() else value
        except yaml.YAMLError as exc:
            raise ConfigError(where, f"--control {key.strip()}", f"unreadable value {value!r}: "
                              f"{str(exc).splitlines()[0]}") from None
    return out


def _under(prefix: str, overrides) -> dict:
    return {k[len(prefix):]: v for k, v in overrides if k.startswith(prefix)}


class Campaign:
    """One campaign folder: ``campaign.json`` (what it is), ``runs.csv``,
    ``scenarios/`` (every run that did not succeed), ``summary.json``, ``plots/``."""

    def __init__(self, spec: Spec, out: Path | None = None):
        spec.validate()
        self.spec = spec
        self.family, base = load_family(spec.family_path)
        self.driver = spec.driver or base.driver
        import drivers
        cls = drivers.get_driver_class(self.driver)
        if not cls.simulated:
            raise ConfigError(spec.family_path, "--driver", f"{self.driver} runs on the wall clock (a bus or the "
                              "robot): a campaign runs simulated backends only")
        if spec.sensors is not None:
            base = replace(base, sensors=replace(base.sensors, mode=spec.sensors))
        elif base.sensors.mode is None and cls.sensor_modes:     # the backend's default, stated
            base = replace(base, sensors=replace(base.sensors, mode=cls.sensor_modes[0]))
        if cls.sensor_modes and base.sensors.mode not in cls.sensor_modes:
            raise ConfigError(spec.family_path, "--sensors", f"the {self.driver} backend has no {base.sensors.mode} "
                              f"sensors (it has {', '.join(cls.sensor_modes)})")
        rendered = base.sensors.mode == "rendered" and "shadow_pass" in (cls.known_options or ())
        if spec.shadow_pass is not None and not rendered:
            raise ConfigError(spec.family_path, "--shadow-pass", "applies to a rendered camera's EGL renderer only "
                              f"(pybullet); this campaign runs {self.driver} with {base.sensors.mode} sensors")
        # the images, and so the outcomes, depend on it: recorded, and a resume must match
        shadow_pass = (spec.shadow_pass or "auto") if rendered else None
        self.options = {"shadow_pass": shadow_pass} if rendered else {}
        digest = family_digest(self.family, base)      # the scenarios drawn; the controller may differ
        self.control = {**control_overrides(spec.control), **_under("control.", spec.overrides)}
        self.impairments = _under("impairments.", spec.overrides)
        base = with_control(base, self.control, "harness campaign --control")
        self._impair(base.impairments, base.Ts)      # a bad value is an error before anything is written
        self.base = base
        self.d_plus = base.control.d_plus
        self.out = Path(out) if out is not None else Path("results") / "campaigns" / self.family.name
        self.meta = {"family": self.family.name, "family_file": str(Path(spec.family_path).resolve()),
                     "family_digest": digest, "seed": spec.seed, "requested_n": spec.n,
                     "requested_in_scope": spec.in_scope, "driver": self.driver, "sensors": base.sensors.mode,
                     "control": self.control, "shadow_pass": shadow_pass, "code_digest": code_digest()}
        if self.impairments:                # absent otherwise: a plain campaign's campaign.json has no such key
            self.meta["impairments"] = self.impairments
        self._lock = None

    def _impair(self, imp, Ts: float):
        """``imp`` with this campaign's ``impairments.KEY`` overrides set."""
        for key, value in self.impairments.items():
            imp = set_key(imp, key, value, "harness campaign --sweep", Ts)
        return imp

    # -- folder ------------------------------------------------------------------
    def check_folder(self) -> dict[int, dict]:
        """The rows already finished; another campaign in the folder (another family,
        seed, backend, overrides or code), or a damaged one, is an error. Writes
        nothing."""
        meta_path = self.out / "campaign.json"
        if self.out.exists() and not self.out.is_dir():
            raise CampaignError(self.out, "--out", "is not a folder")
        if meta_path.exists():
            old = read_meta(meta_path)
            keys = ("family_digest", "seed", "driver", "sensors", "control", "shadow_pass", "impairments",
                    "code_digest")
            # a campaign.json without shadow_pass (an older one's) is not compared on it (its
            # code_digest differs anyway);
            # impairments are recorded only where a campaign sets them
            new = {"impairments": {}, **self.meta}
            diff = [k for k in keys if old.get(k, {} if k == "impairments" else None) != new[k]
                    and (k in old or k != "shadow_pass")]
            if diff:
                why = ("the code changed since its runs (code_digest): compare before and after in two folders"
                       if diff == ["code_digest"] else ", ".join(f"{k} {old.get(k)!r} there, {new[k]!r} here"
                                                                for k in diff))
                raise CampaignError(self.out, "--out", f"holds another campaign ({why}); choose another --out")
        elif (self.out / "runs.csv").exists():
            raise CampaignError(self.out, "--out", "has a runs.csv but no campaign.json; choose another --out")
        return read_runs(self.out / "runs.csv")            # a damaged file is refused before any write

    def open(self) -> dict[int, dict]:
        """Check the folder (``check_folder``: nothing is touched when it fails), then
        lock it, record what it is and return the rows already finished."""
        meta_path = self.out / "campaign.json"
        done = self.check_folder()
        self.out.mkdir(parents=True, exist_ok=True)
        self._lock = _lock(self.out)
        atomic_write(meta_path, lambda fh: json.dump(self.meta, fh, indent=2))
        drop_cut_line(self.out / "runs.csv")
        return done

    def draws(self):
        """The drawn scenarios in index order: --n N draws 0..N-1; --in-scope N draws
        until N are in scope (at most MAX_DRAWS_PER_RUN·N)."""
        spec = self.spec
        limit = spec.n if spec.n is not None else MAX_DRAWS_PER_RUN * spec.in_scope
        kept = 0
        for i in range(limit):
            d = draw_scenario(self.family, self.base, spec.seed, i)
            if d.scenario is not None:
                sc = d.scenario
                if self.impairments:            # over the drawn value, after the scope check: the same scenarios
                    sc = replace(sc, impairments=self._impair(sc.impairments, sc.Ts))
                d = replace(d, scenario=replace(sc, driver=self.driver))
            yield d
            kept += d.scenario is not None
            if spec.in_scope is not None and kept >= spec.in_scope:
                return

    def _task(self, d: Drawn) -> Task:
        doc = scenario_to_dict(d.scenario)
        urdf = Path(doc["robot"]["urdf"])
        if urdf.is_relative_to(REPO):              # workers resolve it against their own package
            doc["robot"]["urdf"] = str(urdf.relative_to(REPO))
        return Task(d.index, doc, self.driver, dict(self.options))

    def _keep_failure(self, d: Drawn, res: dict) -> None:
        """A standalone scenario that ``harness run`` reproduces, with the campaign's
        trace and, for an error, its traceback."""
        folder = self.out / "scenarios"
        stem = f"{d.index:05d}"
        doc = scenario_to_dict(d.scenario)
        head = (f"# {self.family.name} seed {self.spec.seed} #{d.index}: {res['outcome']} on {self.driver}\n"
                f"# reproduce: harness run {folder / stem}.yaml{self._run_flags()}\n")
        atomic_write(folder / f"{stem}.yaml", lambda fh: fh.write(head + yaml.safe_dump(doc, sort_keys=False)))
        if res.get("trace") is not None:
            def w(fh):
                cw = csv.writer(fh)
                cw.writerow(TRACE_COLUMNS)
                cw.writerows(res["trace"])
            atomic_write(folder / f"{stem}.trace.csv", w)
        if res["outcome"] == "error":
            atomic_write(folder / f"{stem}.error.txt", lambda fh: fh.write(res["error"]))

    def _run_flags(self) -> str:
        """The ``harness run`` flags that give a failure's run the campaign's options
        (none where they are ``harness run``'s defaults)."""
        mode = self.options.get("shadow_pass", "auto")
        return "" if mode == "auto" else f" --shadow-pass {mode}"

    # -- run ----------------------------------------------------------------------
    def run(self, workers: int | None = None, backend: str = "local", address: str | None = None,
            quiet: bool = False, timeout_s: float | None = None) -> dict:
        """Run what is not finished yet; ``timeout_s``: the longest one run may take on
        a local worker (then the worker is replaced, the run tried once more)."""
        if timeout_s is not None and not timeout_s > 0:
            raise CampaignError("harness campaign", "--run-timeout", f"must be > 0 s, got {timeout_s}")
        if timeout_s is not None and backend == "ray":
            raise CampaignError("harness campaign", "--run-timeout", "applies to local workers, not --backend ray")
        if backend == "ray":
            try:
                import ray  # noqa: F401
            except ImportError:
                raise CampaignError("harness campaign", "--backend", "ray needs Ray: pip install '.[cluster]'") \
                    from None
        done = self.open()
        workers = workers or os.cpu_count() or 1
        wall0 = time.perf_counter()
        draws = {d.index: d for d in self.draws()}
        todo = [d for i, d in draws.items() if i not in done]
        log = RunLog(self.out / "runs.csv")
        counts = Counter(r["outcome"] for i, r in done.items() if i in draws)
        bar = _progress(len(draws), len(draws) - len(todo), counts, quiet)
        interrupted, results, ran = None, None, [0, 0.0]      # runs, simulated s in this invocation
        shadow_ran = Counter()            # what the rendered runs' shadow pass did (auto: off or on)
        try:
            for d in todo:
                if d.scenario is None:
                    log.append(_row(d, {"index": d.index, "outcome": "rejected", "reason": d.rejected}, self.d_plus))
                    counts["rejected"] += 1
                    bar.step(counts)
            tasks = [self._task(d) for d in todo if d.scenario is not None]
            results = (ray_results(tasks, address, workers) if backend == "ray"
                       else local_results(tasks, workers, timeout_s=timeout_s))
            for res in results:
                d = draws[res["index"]]
                if res["outcome"] != "success":
                    self._keep_failure(d, res)
                log.append(_row(d, res, self.d_plus))
                counts[res["outcome"]] += 1
                ran[0] += 1
                ran[1] += res.get("sim_time_s") or 0.0
                if res.get("shadow_pass") is not None:
                    shadow_ran[res["shadow_pass"]] += 1
                bar.step(counts)
        except KeyboardInterrupt as exc:          # Ctrl-C, or SIGTERM through the CLI
            interrupted = exc
        finally:
            if results is not None:
                results.close()                   # stop the workers (or cancel the Ray tasks) now
            log.close()
            bar.close()
        try:
            summary = write_report(self, read_runs(self.out / "runs.csv"), draws, time.perf_counter() - wall0,
                                   complete=interrupted is None,
                                   workers=workers, backend=backend, ran=ran, shadow_ran=shadow_ran)
        finally:
            self._lock.close()                    # the folder is free once its report is written
        if interrupted is not None:
            raise interrupted
        return summary


class RunLog:
    """runs.csv, appended one flushed row at a time (the header once)."""

    def __init__(self, path: Path):
        new = not path.exists() or path.stat().st_size == 0
        self.fh = open(path, "a", newline="")
        self.csv = csv.DictWriter(self.fh, RUN_COLUMNS)
        if new:
            self.csv.writeheader()
            self.fh.flush()

    def append(self, row: dict) -> None:
        self.csv.writerow(row)
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        self.fh.close()


def read_meta(path: Path) -> dict:
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CampaignError(path, "", f"not a readable campaign.json: {exc}") from None
    if not isinstance(meta, dict):
        raise CampaignError(path, "", "not a campaign.json (a JSON object)")
    return meta


def drop_cut_line(path: Path) -> None:
    """Remove a last line that a crash cut short (no newline): that run is redone."""
    if path.exists():
        data = path.read_bytes()
        if data and not data.endswith(b"\n"):
            with open(path, "r+b") as fh:
                fh.truncate(data.rfind(b"\n") + 1)


def read_runs(path: Path) -> dict[int, dict]:
    """runs.csv's rows by index (a last line cut short by a crash is left out). A
    row with the wrong number of fields, an unknown outcome or an index seen twice
    is an error naming the line."""
    if not path.exists():
        return {}
    data = path.read_bytes()
    data = data[: data.rfind(b"\n") + 1]
    try:
        rows = list(csv.reader(data.decode().splitlines()))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise CampaignError(path, "", f"not a runs.csv: {exc}") from None
    if not rows:
        return {}
    columns = rows[0]
    if columns not in (RUN_COLUMNS, _BEFORE_ROBUSTNESS, _BEFORE_TIMING):
        raise CampaignError(path, "line 1", "not a runs.csv of this version (its header differs)")
    out: dict[int, dict] = {}
    for n, row in enumerate(rows[1:], start=2):
        if len(row) != len(columns):
            raise CampaignError(path, f"line {n}", f"has {len(row)} fields, not {len(columns)}")
        r = {k: "" for k in RUN_COLUMNS} | dict(zip(columns, row))
        if r["outcome"] not in OUTCOMES or not r["index"].isdigit():
            raise CampaignError(path, f"line {n}", f"index {r['index']!r}, outcome {r['outcome']!r}: not a run row")
        if int(r["index"]) in out:
            raise CampaignError(path, f"line {n}", f"index {r['index']} again (two campaigns wrote this folder?)")
        out[int(r["index"])] = r
    return out


def _lock(folder: Path):
    """An exclusive lock on the folder for this campaign's lifetime."""
    import fcntl

    fh = open(folder / ".lock", "w")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        raise CampaignError(folder, "--out", "another campaign is running in this folder") from None
    return fh


def code_digest() -> str:
    """What the outcomes depend on besides the scenarios: this package's code and
    shipped configs, URDF and assets."""
    from importlib import resources as ir

    from harness import resources

    h = hashlib.sha256()
    # the packages where they are imported from (a checkout or site-packages), the
    # shipped files where harness.resources finds them
    tops = [(top, Path(str(ir.files(top)))) for top in ("harness", "drivers")]
    tops += [(top, resources.path(top)) for top in resources.TOPS]
    for top, folder in tops:
        for p in sorted(folder.rglob("*")):
            if p.is_file() and p.suffix in (".py", ".yaml", ".urdf", ".dbc", ".obj", ".png") \
                    and resources.SHIPPED not in p.relative_to(folder).parts[:1]:
                h.update(f"{top}/{p.relative_to(folder).as_posix()}".encode())
                h.update(p.read_bytes())
    return h.hexdigest()[:16]


class _progress:
    """tqdm with the counts per outcome and the time left (nothing with ``quiet``)."""

    def __init__(self, total: int, initial: int, counts: Counter, quiet: bool):
        self.bar = None
        if not quiet:
            from tqdm import tqdm
            self.bar = tqdm(total=total, initial=initial, unit="run", file=sys.stderr, dynamic_ncols=True)
            self._post(counts)

    def _post(self, counts: Counter) -> None:
        self.bar.set_postfix_str(" ".join(f"{k}={counts[k]}" for k in OUTCOMES if counts[k]), refresh=False)

    def step(self, counts: Counter) -> None:
        if self.bar is not None:
            self._post(counts)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

