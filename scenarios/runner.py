"""The sweep runner shared by every scenario: many reproducible trials, streamed to disk, resumable.

A trial is ``(scenario, config, seed)``; trial ``i`` of a sweep with seed ``S``
uses :func:`trial_seed` ``(S, i)``.  Workers receive only plain data (the
scenario name, the config as a dict and the seed) and rebuild everything —
GTSAM graphs holding CustomFactors cannot be pickled (docs/engine-notes.md).

Layout of an output folder ``DIR``:

* ``DIR/config.json`` — scenario, the config actually used, the sweep seed and its digest;
* ``DIR/trials.jsonl`` — one line per finished trial, appended (and fsync'ed) as
  trials finish, so a killed sweep loses at most the trials still running;
  re-running with the same ``DIR`` drops a last line cut by the kill, skips every
  trial already on disk and refuses (ConfigError) if the folder holds trials of
  another config;
* ``DIR/summary.json`` and the scenario's PNG figures (see :mod:`manipgraph.scenarios.report`);
* ``DIR/trial_<i>.rrd`` — the 3-D recording of trial ``i`` when the sweep records it
  (``run_sweep(record=…)``, ``manipgraph run --record``; view with ``manipgraph view``).

A trial that raises is not written; the other trials still run and are
written, then the sweep raises :class:`TrialError` naming the first failed
trial's index and seed (re-running resumes from everything on disk).

Safety of the folder and the processes:

* ``DIR/.lock`` is held (``flock``, released by the kernel even when the sweep is killed) for the whole
  sweep and removed when it ends: a second sweep into the same folder is a ConfigError instead of duplicate trials;
* the folder is checked (its ``config.json`` and every line of ``trials.jsonl`` against this sweep's digest)
  before ``config.json`` is written, so a refused run leaves the folder as it was;
* Ctrl-C (SIGINT) stops the sweep: running trials are abandoned, the finished ones stay on disk, and
  :class:`~manipgraph.errors.Interrupted` says how many (the CLI exits with 130);
* pool workers ignore SIGINT (the parent decides) and exit on their own within a second when the parent
  dies, even by SIGKILL (each watches its parent's pid), so no orphan keeps computing.

Execution: ``workers=1`` runs in-process; otherwise a local process pool
(``spawn`` start method: scripts need an ``if __name__ == "__main__":`` guard);
``scheduler=ADDRESS`` sends the same trials to a Dask distributed cluster, whose
own workers set the parallelism (``workers`` and ``scheduler`` together are a ConfigError).
"""

from __future__ import annotations

import fcntl
import json
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Collection, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from manipgraph.errors import ConfigError, Interrupted, TrialError
from manipgraph.scenarios import registry, report
from manipgraph.scenarios.config import build_config, config_digest

_THREAD_LIMITS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
CONFIG_FILE = "config.json"
TRIALS_FILE = "trials.jsonl"
RECORDING = "trial_{}.rrd"  # a recorded trial's 3-D recording, beside TRIALS_FILE
LOCK_FILE = ".lock"
_PARENT_POLL_S = 0.25  # how often a pool worker checks that its parent is alive


@dataclass(frozen=True)
class _Failure:
    """What a trial raised, as plain strings (any exception crosses a process boundary this way)."""

    message: str  # "ExceptionType: message", on one line
    traceback: str


@dataclass(frozen=True)
class SweepResult:
    out: Path
    summary: dict
    figures: list[Path]
    computed: int  # trials run by this call
    reused: int  # trials found on disk from an earlier (possibly killed) run


def trial_seed(sweep_seed: int, index: int) -> int:
    """The seed of trial ``index`` of a sweep seeded ``sweep_seed`` (independent streams per trial).

    64 bits, so that two trials of even a very large sweep share a seed with negligible probability
    (about n² / 2⁶⁵ for n trials; 32 bits would collide at ~1 % by 10,000 trials)."""
    return int(np.random.SeedSequence([int(sweep_seed), int(index)]).generate_state(1, dtype=np.uint64)[0])


def run_trial(scenario: str, config_data: dict, seed: int, record_to: str | None = None) -> dict:
    """Worker entry point: rebuild the scenario and its config from plain data, run one trial; with
    ``record_to`` (an ``.rrd`` path) the trial writes its 3-D recording there."""
    sc = registry.get(scenario)
    config = sc.config_cls.model_validate(config_data)
    if record_to is None:
        return sc.run_trial(config, int(seed))
    from manipgraph.io.recording import Recording

    with Recording(record_to, name=f"{scenario} trial seed {seed}", plots=sc.plots) as rec:
        return sc.run_trial(config, int(seed), record=rec)


def run_sweep(scenario: str, *, trials: int, out: str | Path, seed: int = 0, overrides: Iterable[str] = (),
              workers: int | None = None, scheduler: str | None = None, progress: bool | None = None,
              record: bool | Collection[int] = False) -> SweepResult:
    """Run (or resume) ``trials`` trials of ``scenario`` into ``out``; write the summary and figures.

    ``record``: which trials write a 3-D recording ``out/trial_<i>.rrd`` (True: every trial; or a collection of
    indices); a trial already on disk from an earlier run is not run again, so it is not recorded.

    Raises :class:`TrialError` after writing every other trial if some trials raised."""
    sc = registry.get(scenario)
    if int(trials) < 1:
        raise ConfigError(f"--trials must be ≥ 1, got {trials}")
    if not 0 <= int(seed) < 2 ** 64:
        raise ConfigError(f"--seed must be ≥ 0 and < 2^64 (a numpy SeedSequence entropy), got {seed}")
    if workers is not None and int(workers) < 1:
        raise ConfigError(f"--workers must be ≥ 1, got {workers}")
    if workers is not None and scheduler is not None:
        raise ConfigError(f"--workers {workers} with --scheduler {scheduler}: the Dask cluster's workers run the "
                          "trials; drop --workers (or drop --scheduler to run a local pool)")
    config = build_config(sc.config_cls, overrides=overrides)
    digest = config_digest(scenario, config, seed)
    out = _folder(Path(out))
    with _locked(out):
        config_data = config.model_dump(mode="json")
        _check_folder(out, scenario, config_data, seed, digest)
        done = _load_trials(out / TRIALS_FILE, digest)
        _write_config(out, scenario, config_data, seed, digest)  # only once the folder is accepted
        pending = [i for i in range(int(trials)) if i not in done]
        reused = int(trials) - len(pending)
        recorded = set(range(int(trials))) if record is True else set(record or ())
        jobs = [(i, trial_seed(seed, i), str(out / RECORDING.format(i)) if i in recorded else None) for i in pending]
        show = sys.stderr.isatty() if progress is None else progress
        failed: list[tuple[int, int, _Failure]] = []
        try:
            with open(out / TRIALS_FILE, "a", encoding="utf-8") as sink, _Progress(show, len(jobs), sc.title) as bar:
                for index, s, outcome, wall in _execute(scenario, config_data, jobs, workers, scheduler):
                    bar.advance()
                    if isinstance(outcome, _Failure):
                        failed.append((index, s, outcome))
                        continue
                    line = json.dumps({"index": index, "seed": s, "digest": digest, "wall_s": round(wall, 4),
                                       "finished_at": round(time.time(), 3), "result": outcome},
                                      separators=(",", ":"))
                    sink.write(line + "\n")
                    sink.flush()
                    os.fsync(sink.fileno())
                    done[index] = json.loads(line)
        except KeyboardInterrupt:  # saved = complete lines (the file was cleaned on load; a cut last line is not)
            saved = (out / TRIALS_FILE).read_text(encoding="utf-8").count("\n")
            raise Interrupted(f"interrupted: {saved} trials saved in {out / TRIALS_FILE}; re-run to resume") from None
    if failed:
        raise _trial_error(scenario, failed, len(done), out / TRIALS_FILE)
    records = [done[i] for i in range(int(trials))]
    summary, figures = report.write_report(sc, records, out)
    return SweepResult(out=out, summary=summary, figures=figures, computed=len(jobs), reused=reused)


def _folder(out: Path) -> Path:
    """``out`` created if needed; a file or an uncreatable path is a ConfigError naming ``--out``."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: is a file, not a folder; choose another --out (a folder, new or of this "
                          "sweep)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot be created ({exc.strerror}); choose another --out") from None
    return out


@contextmanager
def _locked(out: Path):
    """Hold ``out/.lock`` exclusively for the sweep (the kernel drops it when the process dies); the file is
    removed when the sweep ends.  A lock taken on a file another sweep removed meanwhile is taken again on
    the file now at the path, so two sweeps never hold different files of the same name."""
    path = out / LOCK_FILE
    while True:
        handle = open(path, "a+", encoding="utf-8")  # noqa: SIM115 (closed below or by the with block)
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "?"
            handle.close()
            raise ConfigError(f"--out {out}: another sweep (pid {holder}) is writing to this folder; wait for it "
                              "to finish or choose another --out") from None
        try:
            same = os.stat(path).st_ino == os.fstat(handle.fileno()).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        handle.close()
    with handle:
        handle.seek(0)
        handle.truncate()
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        try:
            yield
        finally:
            path.unlink(missing_ok=True)  # while still held: a sweep that opens it now finds it removed
            fcntl.flock(handle, fcntl.LOCK_UN)


def _trial_error(scenario: str, failed: list[tuple[int, int, _Failure]], n_done: int, path: Path) -> TrialError:
    index, s, first = min(failed, key=lambda f: f[0])
    others = sorted(i for i, _, _ in failed if i != index)
    also = f"; trials {others[:10]}{' …' if len(others) > 10 else ''} failed too" if others else ""
    err = TrialError(f"{scenario} trial {index} (seed {s}) raised {first.message}{also}; the {n_done} finished "
                     f"trials are saved in {path}: fix the cause and re-run the same command to resume (one trial "
                     f"alone: manipgraph.scenarios.runner.run_trial({scenario!r}, <config of config.json>, {s}))")
    err.add_note(f"trial {index} traceback (in its worker):\n{first.traceback}")
    return err


def _execute(scenario: str, config_data: dict, jobs: list[tuple[int, int, str | None]], workers: int | None,
             scheduler: str | None) -> Iterator[tuple[int, int, dict | _Failure, float]]:
    """Yield ``(index, seed, result or _Failure, wall_s)`` for every job as it finishes, in completion order."""
    if not jobs:
        return
    if scheduler is not None:
        yield from _execute_dask(scenario, config_data, jobs, scheduler)
        return
    n = min(int(workers or os.cpu_count() or 1), len(jobs))
    if n == 1:
        for index, s, record_to in jobs:
            yield (index, s, *_timed(scenario, config_data, s, record_to))
        return
    pool = ProcessPoolExecutor(max_workers=n, mp_context=get_context("spawn"), initializer=_worker_init,
                               initargs=(os.getpid(),))
    finished = False
    try:
        with _single_threaded_children():  # the workers spawn on the first submits
            futures = {pool.submit(_timed, scenario, config_data, s, record_to): (index, s)
                       for index, s, record_to in jobs}
        for fut in as_completed(futures):
            index, s = futures[fut]
            yield (index, s, *fut.result())
        finished = True
    finally:
        if finished:
            pool.shutdown(wait=True)
        else:  # interrupted or abandoned: running trials are dropped, not waited for
            workers_alive = list(getattr(pool, "_processes", {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for proc in workers_alive:
                proc.terminate()
            for proc in workers_alive:
                proc.join(timeout=5)
            # With its workers gone the pool's management thread ends; join it here, or the interpreter's exit
            # hook joins it later against closed pipes and prints a traceback after the one-line message.
            pool.shutdown(wait=True)


def _worker_init(parent_pid: int) -> None:
    """Pool worker set-up: ignore SIGINT (the parent handles Ctrl-C and stops the pool) and exit as soon as the
    parent is gone — a SIGKILLed parent cannot stop its pool, and orphaned workers would compute on."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(_PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


@contextmanager
def _single_threaded_children():
    """Processes started inside get one BLAS / OpenMP / numba thread each, unless the user set a number.

    A pool already runs one trial per core; each worker's own thread pools (OpenBLAS, torch's OpenMP,
    open3d) would otherwise start a thread per core too and contend.  A spawned child copies the parent's
    environment when it starts, before it loads those libraries, so the limits are set in the parent for
    the moment of the spawn and restored after.
    """
    saved = {name: os.environ.get(name) for name in _THREAD_LIMITS}
    for name in _THREAD_LIMITS:
        os.environ.setdefault(name, "1")
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _execute_dask(scenario: str, config_data: dict, jobs: list[tuple[int, int, str | None]], address: str):
    from distributed import Client
    from distributed import as_completed as dask_completed

    try:
        client = Client(address, timeout="5s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"--scheduler {address!r}: cannot connect to a Dask scheduler ({exc}); "
                          "start one (dask scheduler / LocalCluster) or drop --scheduler") from None
    with client:
        futures = {client.submit(_timed, scenario, config_data, s, record_to, pure=False): (index, s)
                   for index, s, record_to in jobs}
        try:
            for fut in dask_completed(list(futures)):
                index, s = futures[fut]
                yield (index, s, *fut.result())
        finally:
            client.cancel(list(futures))


def _timed(scenario: str, config_data: dict, seed: int, record_to: str | None) -> tuple[dict | _Failure, float]:
    """One trial and its wall time; what it raises is returned as a :class:`_Failure`, so one failed trial
    leaves every other trial of the sweep running."""
    t0 = time.perf_counter()
    try:
        outcome: dict | _Failure = run_trial(scenario, config_data, seed, record_to)
    except Exception as exc:  # any exception of a trial: reported with its index and seed by run_sweep
        outcome = _Failure(" ".join(f"{type(exc).__name__}: {exc}".split()), traceback.format_exc())
    return outcome, time.perf_counter() - t0


def _check_folder(out: Path, scenario: str, config_data: dict, seed: int, digest: str) -> None:
    """Refuse a folder whose ``config.json`` describes another sweep (nothing is written)."""
    path = out / CONFIG_FILE
    if not path.exists():
        return
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError:
        raise ConfigError(f"{path}: not valid JSON; delete the folder or choose another --out") from None
    if old.get("digest") != digest:
        changed = sorted(k for k in set(config_data) | set(old.get("config", {}))
                         if config_data.get(k) != old.get("config", {}).get(k))
        what = ([f"scenario {old.get('scenario')!r}"] if old.get("scenario") != scenario else []) + \
               ([f"seed {old.get('seed')}"] if old.get("seed") != int(seed) else []) + changed
        raise ConfigError(f"--out {out}: holds trials of a different sweep (differs in: {', '.join(what) or '?'}); "
                          "re-run with the same --set/--seed to resume, or choose another --out")


def _write_config(out: Path, scenario: str, config_data: dict, seed: int, digest: str) -> None:
    """Write ``config.json`` (atomically) unless it is there already (then it describes this sweep)."""
    path = out / CONFIG_FILE
    if path.exists():
        return
    meta = {"scenario": scenario, "seed": int(seed), "digest": digest, "config": config_data}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _load_trials(path: Path, digest: str) -> dict[int, dict]:
    """Finished trials on disk, by index; a trial of another config is a ConfigError.

    The last line is dropped if it does not end in a newline (a kill cut it mid-write), and so is any line
    that is not a trial record; duplicates keep the first copy.  If anything was dropped the file is
    rewritten (atomically) without it, so that it ends in a newline before the sweep appends to it."""
    if not path.exists():
        return {}
    done: dict[int, dict] = {}
    *lines, cut = path.read_text(encoding="utf-8").split("\n")  # cut: "" unless the last line is unterminated
    clean = []
    for n, line in enumerate(lines):
        try:
            rec = json.loads(line)
            index = int(rec["index"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue
        if rec.get("digest") != digest:
            raise ConfigError(f"{path}: line {n + 1} is a trial of another config (digest {rec.get('digest')} ≠ "
                              f"{digest}); choose another --out")
        if index not in done:
            done[index] = rec
            clean.append(line)
    if cut or len(clean) != len(lines):
        tmp = path.with_suffix(".jsonl.tmp")
        tmp.write_text("".join(line + "\n" for line in clean), encoding="utf-8")
        os.replace(tmp, path)
    return done


class _Progress:
    """A rich progress bar on stderr (or nothing when ``show`` is false)."""

    def __init__(self, show: bool, total: int, title: str):
        self._bar = None
        if show and total:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn, TimeRemainingColumn

            self._bar = Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn(), TimeRemainingColumn(), console=Console(stderr=True))
            self._task = self._bar.add_task(title, total=total)

    def __enter__(self):
        if self._bar is not None:
            self._bar.start()
        return self

    def advance(self) -> None:
        if self._bar is not None:
            self._bar.advance(self._task)

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.stop()
        return False
