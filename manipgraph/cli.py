"""The ``manipgraph`` command line: a thin typer layer over library functions.

The error path, one place for every command:

* known errors (:class:`manipgraph.errors.ManipgraphError`) print as one line and exit with status 1;
* usage errors (a mistyped option, a non-integer value, a missing argument) print click's usage message and
  exit with its status (2) — typer raises its own vendored copies of click's exceptions, so both are caught;
* an interrupt (Ctrl-C) prints ``interrupted: N trials saved; re-run to resume`` and exits with 130 (128 +
  SIGINT, as a shell reports it), so ``manipgraph run … && next`` stops;
* anything else is a bug and prints its traceback.
"""

from __future__ import annotations

import sys

import typer

from manipgraph.errors import Interrupted, ManipgraphError

app = typer.Typer(
    name="manipgraph",
    help="Probabilistic state estimation for robotic manipulation (GTSAM pose graphs).\n\n"
         "Examples:\n\n"
         "  manipgraph objects                      # the built-in object catalogue\n\n"
         "  manipgraph demo                         # the main job on its embedded default\n\n"
         "  manipgraph track BAG --rig RIG --out DIR  # a recording to TUM trajectories with covariances\n\n"
         "  manipgraph rig --schema                  # every rig key: its type, default and meaning",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.command()
def objects() -> None:
    """List the built-in object models with their size (mm) and symmetry.

    Example: manipgraph objects
    """
    from rich.table import Table

    from manipgraph import objects as catalogue_module
    from manipgraph.console import console

    table = Table(title="manipgraph object catalogue")
    for column in ("name", "extent x×y×z (mm)", "symmetry"):
        table.add_column(column)
    for name, extent, symmetry in catalogue_module.catalogue():
        table.add_row(name, " × ".join(f"{1000 * e:.1f}" for e in extent), symmetry)
    console().print(table)


@app.command()
def run(
    scenario: str = typer.Argument(..., help="scenario name (e.g. rubiks)"),
    trials: int = typer.Option(None, "--trials", "-n", help="number of trials (default: the scenario's demo count)"),
    seed: int = typer.Option(0, "--seed", help="sweep seed: trial i uses a seed derived from (seed, i)"),
    out: str = typer.Option(None, "--out", "-o", help="output folder (default runs/SCENARIO); re-run to resume"),
    set_: list[str] = typer.Option([], "--set", help="override a config key: --set errors.tof_sigma=0.002"),
    workers: int = typer.Option(None, "--workers", "-j", help="local worker processes (default: all cores)"),
    scheduler: str = typer.Option(None, "--scheduler", help="Dask scheduler address (tcp://host:8786)"),
    record: bool = typer.Option(False, "--record", help="write a 3-D recording of every trial run: trial_<i>.rrd "
                                "beside trials.jsonl (view one with `manipgraph view`)"),
) -> None:
    """Run (or resume) a sweep of SCENARIO's trials; writes trials.jsonl, summary.json, figures; prints the table.

    Example: manipgraph run rubiks --trials 200 --workers 2 --out runs/rubiks-200
    """
    _sweep(scenario, trials, seed, out, set_, workers, scheduler, record)


@app.command()
def estimators(
    scenario: str = typer.Argument(..., help="scenario name (e.g. can)"),
    kinds: str = typer.Option("lm,gauss_newton,dogleg,gnc,isam2,fixed_lag,ekf,ukf", "--kinds", help=(
        "comma-separated estimator kinds, each run on the same trials")),
    trials: int = typer.Option(5, "--trials", "-n", help="trials per kind"),
    seed: int = typer.Option(0, "--seed", help="sweep seed (the same for every kind)"),
    out: str = typer.Option(None, "--out", "-o", help="output folder (default runs/SCENARIO-estimators): one "
                            "sweep folder per kind; re-run to resume"),
    set_: list[str] = typer.Option([], "--set", help="override a config key for every kind: --set methods=graph"),  # noqa: B008
    workers: int = typer.Option(None, "--workers", "-j", help="local worker processes (default: all cores)"),
) -> None:
    """A filter-vs-smoother study: SCENARIO's sweep under each estimator kind (--set estimator.kind=KIND) on the
    same trials, one table of the scenario's metrics and the median ms per trial (docs/estimators.md).

    Example: manipgraph estimators can --kinds dogleg,isam2,fixed_lag,ekf,ukf --trials 5 --set methods=graph
    """
    from manipgraph.console import console
    from manipgraph.scenarios.study import estimator_study, study_table

    results = estimator_study(scenario, [k.strip() for k in kinds.split(",") if k.strip()], trials=trials,
                              out=out or f"runs/{scenario}-estimators", seed=seed, overrides=set_, workers=workers)
    console().print(study_table(scenario, results))


@app.command()
def demo(
    workers: int = typer.Option(None, "--workers", "-j", help="local worker processes (default: all cores)"),
) -> None:
    """The main job on its default: `run rubiks` with the demo config (10 trials) into runs/rubiks-demo;
    the first trial is recorded (runs/rubiks-demo/trial_0.rrd, see `manipgraph view`).

    Example: manipgraph demo
    """
    _sweep("rubiks", None, 0, "runs/rubiks-demo", [], workers, None, {0})


@app.command()
def view(
    path: str = typer.Argument(..., help="a recording written by `run --record` (DIR/trial_<i>.rrd)"),
    port: int = typer.Option(None, "--port", help="HTTP port of the viewer page (default: a free port)"),
    open_browser: bool = typer.Option(False, "--open", help="also open the page in this machine's browser"),
) -> None:
    """Serve the recording PATH in rerun's web viewer on localhost and print its URL; Ctrl-C stops it.

    Example: manipgraph view runs/rubiks-demo/trial_0.rrd
    """
    from manipgraph.io.recording import serve

    with serve(path, web_port=port) as viewer:
        typer.echo(f"viewer: {viewer.url}  (Ctrl-C stops it)")
        if open_browser:
            import webbrowser

            webbrowser.open(viewer.url)
        viewer.wait()


@app.command("train-matcher")
def train_matcher(
    out: str = typer.Option(None, "--out", "-o", help="weights file (default: the package's shipped weights)"),
    objects_: int = typer.Option(60, "--objects", help="random primitive stacks rendered"),
    grasps: int = typer.Option(10, "--grasps", help="random grasps per stack"),
    epochs: int = typer.Option(8, "--epochs", help="training epochs of each autoencoder"),
    seed: int = typer.Option(0, "--seed", help="seed of the objects, grasps, noise and weights"),
) -> None:
    """Train the template matcher's autoencoders on random primitive stacks (the in-hand RGB+GelSight paper, §IV).

    Deterministic from --seed; the defaults reproduce the shipped weights.
    Example: manipgraph train-matcher --out /tmp/encoders.pt
    """
    import time
    from importlib import resources
    from pathlib import Path

    from manipgraph.console import console
    from manipgraph.frontends.template import WEIGHTS, save_encoders
    from manipgraph.sim.templates import robotiq_rig, train_encoders

    con = console()
    t0 = time.perf_counter()

    def progress(stage: str, i: int, total: int, loss: float) -> None:
        extra = "" if loss != loss else f"  loss {loss:.4g}"
        con.print(f"{stage}: {i}/{total}{extra}  ({time.perf_counter() - t0:.0f} s)")

    encoders, meta = train_encoders(robotiq_rig(), n_objects=objects_, grasps_per_object=grasps, epochs=epochs,
                                    seed=seed, progress=progress)
    meta["train_s"] = round(time.perf_counter() - t0, 1)
    path = Path(out) if out else Path(str(resources.files("manipgraph.frontends") / WEIGHTS))
    save_encoders(encoders, path, meta)
    con.print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB) in {meta['train_s']} s: {meta}")


@app.command()
def track(
    bag: str = typer.Argument(..., help="ROS 1 .bag file, or ROS 2 bag folder (sqlite3 or MCAP storage)"),
    rig: str = typer.Option(..., "--rig", "-r", help="rig file (YAML or TOML): object, sensors, topics, noise"),
    out: str = typer.Option(..., "--out", "-o", help="output folder: online.tum, smoothed.tum, covariances, report"),
    record: bool = typer.Option(False, "--record", help="also write track.rrd, the 3-D recording (manipgraph view)"),
    set_: list[str] = typer.Option([], "--set", help="override a rig key: --set estimator.kind=fixed_lag"),  # noqa: B008
) -> None:
    """Track the object through a recording: the rig's online estimator message by message (iSAM2 unless
    `estimator.kind` says otherwise), then the batch smoother (smoothed); writes TUM trajectories, 6×6
    covariances, report.json and, with ground truth, errors.json.

    Examples:

      manipgraph export can --trials 20 --out runs/can.bag2

      manipgraph track runs/can.bag2 --rig examples/rigs/can.yaml --out runs/can-track

      evo_ape tum runs/can-track/ground_truth.tum runs/can-track/smoothed.tum

      manipgraph track runs/can.bag2 --rig examples/rigs/can.yaml --out runs/can-track --record

      manipgraph view runs/can-track/track.rrd

      manipgraph track runs/can.bag2 --rig examples/rigs/can.yaml --out runs/can-ekf --set estimator.kind=ekf

    Ctrl-C stops after the current step and writes the online results so far (report.json says interrupted).
    """
    from rich.progress import Progress
    from rich.table import Table

    from manipgraph.console import console
    from manipgraph.io import rig as rig_file
    from manipgraph.tracking.pipeline import track as track_bag

    spec = rig_file.load(rig, set_)
    try:
        with Progress(console=console(), transient=True) as bar:
            task = bar.add_task("reading", total=None)
            result = track_bag(bag, spec, out, record=record,
                               progress=lambda done, total: bar.update(task, completed=done, total=total))
    except KeyboardInterrupt:
        typer.echo(f"interrupted: the online estimate of the steps done is in {out} (report.json: interrupted)",
                   err=True)
        raise SystemExit(130) from None
    shown = console()
    for line in result.skipped:
        shown.print(f"skipped: {line}")
    for line in result.rejected:
        shown.print(f"rejected: {line}")
    if result.errors:
        table = Table(title=f"errors against ground truth over {len(result.stamps)} steps (mm, mrad)")
        for column in ("estimate", "ATE", "RPE", *(f"|{a}|" for a in ("x", "y", "z", "roll", "pitch", "yaw"))):
            table.add_column(column)
        for name, e in result.errors.items():
            rpe = "—" if e["rpe_m"] is None else f"{1e3 * e['rpe_m']:.3f}"
            table.add_row(name, f"{1e3 * e['ate_m']:.3f}", rpe,
                          *(f"{1e3 * e[f'mae_{a}']:.3f}" for a in ("x", "y", "z", "roll", "pitch", "yaw")))
        shown.print(table)
    shown.print(f"{len(result.stamps)} steps from {result.messages} messages; wrote {result.out}")


@app.command()
def rig(
    path: str = typer.Argument(None, help="a rig file to check (YAML or TOML)"),
    schema: bool = typer.Option(False, "--schema", help="print the rig file's reference (every key, type, default)"),
) -> None:
    """Check a rig file, or print the reference of every rig key (generated from the rig's models; docs/rig.md).

    Examples:

      manipgraph rig --schema

      manipgraph rig examples/rigs/can.yaml
    """
    from manipgraph.console import console
    from manipgraph.errors import ConfigError
    from manipgraph.io import rig as rig_file

    if schema:
        typer.echo(rig_file.reference())
        return
    if path is None:
        raise ConfigError("rig: give a rig file to check, or --schema for the reference of every key")
    spec = rig_file.load(path)
    sensors = [s.name for group in (spec.cameras, spec.tactile, spec.ranges, spec.joints, spec.clouds) for s in group]
    console().print(f"{path}: a valid rig ({len(sensors)} sensors: {', '.join(sensors) or 'none'})")


@app.command()
def export(
    scenario: str = typer.Argument(..., help="scenario to export (can, rubiks)"),
    out: str = typer.Option(..., "--out", "-o", help="new bag path (a folder for ros2/mcap, a .bag file for ros1)"),
    trials: int = typer.Option(1, "--trials", "-n", help=(
        "can: trials, one step each, stamped 0.1 s apart; rubiks: 1 (a recording is one trial's run)")),
    seed: int = typer.Option(0, "--seed", help="sweep seed: trial i uses the seed `run` gives trial i"),
    fmt: str = typer.Option("ros2", "--format", "-f", help="ros2 (sqlite3), mcap or ros1"),
    pads: int = typer.Option(1, "--pads", help="GelSight pads per trial (1 or 2)"),
    set_: list[str] = typer.Option([], "--set", help="override a config key: --set image.translation=0.05"),  # noqa: B008
) -> None:
    """Write SCENARIO's trials (measurement stream and ground truth) as a ROS 2 bag, MCAP or ROS 1 bag.

    Examples:

      manipgraph export can --trials 20 --out runs/can.bag2

      manipgraph export can --trials 5 --format ros1 --out runs/can.bag

      manipgraph export rubiks --seed 3 --format mcap --out runs/rubiks
    """
    from manipgraph.console import console
    from manipgraph.errors import ConfigError
    from manipgraph.scenarios import registry, runner
    from manipgraph.scenarios.config import build_config

    if scenario not in ("can", "rubiks"):
        raise ConfigError(f"export: {scenario!r} cannot be exported yet; the can and rubiks scenarios can")
    config = build_config(registry.get(scenario).config_cls, overrides=set_)
    if scenario == "rubiks":
        from manipgraph.scenarios.rubiks.export import export as export_rubiks

        if trials != 1 or pads != 1:
            raise ConfigError("export rubiks: one trial per recording (--trials 1) and no --pads")
        done = export_rubiks(config, runner.trial_seed(seed, 0), out, fmt=fmt)
        console().print(f"rubiks trial ({len(done.stamps)} scans, {'solved' if done.solved else 'failed'}) "
                        f"written to {done.path}")
        return
    from manipgraph.scenarios.can.export import export as export_can

    path = export_can(config, [runner.trial_seed(seed, i) for i in range(trials)], out, fmt=fmt, pads=pads)
    console().print(f"{trials} {scenario} trials written to {path}")


def _sweep(scenario: str, trials: int | None, seed: int, out: str | None, sets: list[str], workers: int | None,
           scheduler: str | None, record: bool | set[int]) -> None:
    from manipgraph.console import console
    from manipgraph.scenarios import registry, report, runner

    sc = registry.get(scenario)
    result = runner.run_sweep(scenario, trials=sc.demo_trials if trials is None else trials,
                              out=out or f"runs/{scenario}", seed=seed, overrides=sets, workers=workers,
                              scheduler=scheduler, record=record)
    out_console = console()
    out_console.print(report.summary_table(sc, result.summary))
    out_console.print(f"{result.computed} trials run, {result.reused} reused from {result.out}; "
                  f"figures: {', '.join(str(p) for p in result.figures)}")


def main() -> None:
    """Console entry point: one-line messages for known errors, click's usage messages, exit 130 on interrupt."""
    try:
        status = app(standalone_mode=False)  # typer returns 130 for a Ctrl-C it caught (an int, not an exception)
    except Interrupted as exc:
        typer.echo(str(exc), err=True)
        sys.exit(130)
    except ManipgraphError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(1)
    except _CLICK_ERRORS as exc:  # usage errors carry their own message and exit code
        exc.show()
        sys.exit(exc.exit_code)
    except typer.Abort:  # end of input at a prompt
        sys.exit(1)
    if isinstance(status, int) and status:
        if status == 130:
            typer.echo("interrupted", err=True)
        sys.exit(status)


def _click_errors() -> tuple[type[Exception], ...]:
    """click's ClickException and typer's vendored copy of it (typer ≥ 0.16 raises the copy)."""
    import click

    vendored = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")
    return (click.ClickException, vendored)


_CLICK_ERRORS = _click_errors()
