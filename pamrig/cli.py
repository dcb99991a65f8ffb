"""The ``pamrig`` command. Heavy imports live inside the commands, so ``--help`` is fast."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import click

from drivers.rigs.motor import RPM_PER_VOLT
from sim_backend.params import shipped_listing

from . import __version__
from .streams import guard_streams, isatty, restore_streams



class BackendName(click.ParamType):
    """A backend's name: the built-in ones or any registered under ``pamrig.backends``
    (looked up when the option is used, so ``--help`` stays fast)."""

    name = "backend"

    def convert(self, value, param, ctx):
        from drivers.registry import available
        known = available()
        if value not in known:
            self.fail(f"{value!r} is not a backend; allowed: {', '.join(sorted(known))}", param, ctx)
        return value

    def get_metavar(self, param, ctx=None) -> str:
        return "[sim|daqmx|serial|PLUGIN]"


BACKEND_CHOICES = BackendName()


def kind_options(command):
    """The options every registered experiment kind declares (``pamrig.kinds``), each once,
    its help naming the kinds that take it: ``--hold-s  arm-step/arm-sine: time on the target [s] (4).``"""
    from .kinds import option_help, options

    for name, takers in reversed(list(options().items())):
        p = takers[0][1]
        kind = {"float": float, "int": int, "choice": str}.get(p.type) or click.Path(dir_okay=False, path_type=Path)
        command = click.option(p.flag, name, type=kind, default=None, help=option_help(takers))(command)
    return command


def _run_help() -> str:
    from .kinds import grammar
    return (f"""Run the experiment NAME (e.g. p7a15sp86, p8a40) and record it.

    NAME is one of the kinds' (m for minus: arm-stepm20): {grammar()}. Without a version
    the next free one is used; a run file is never overwritten. Each kind takes the
    options whose help names it. Exit status: 0 done, 1 failed, 2 bad name or option,
    130 interrupted.
    """)


#: a seed of numpy's generators
SEED = click.IntRange(0, 2**32 - 1)
#: a campaign with more runs than this asks before it starts (unless --yes)
LARGE_CAMPAIGN = 50


class _Progress:
    """One status line on a terminal (stderr); phase changes only elsewhere."""

    def __init__(self, name: str):
        self.name = name
        self.tty = isatty(sys.stderr)
        self.phase = None
        self.last_len = 0

    def __call__(self, p) -> None:
        try:
            self._show(p)
        except (OSError, ValueError, AttributeError):   # stderr closed or gone: the run goes on
            self.tty = False
            self.phase = p.phase

    def _show(self, p) -> None:
        speed = "" if p.speed_rpm is None else f"  {p.speed_rpm:7.1f} rpm"
        if self.tty:
            line = f"{self.name}  {p.phase:<13} t = {p.t_s:6.2f} s{speed}"
            sys.stderr.write("\r" + line.ljust(self.last_len))
            sys.stderr.flush()
            self.last_len = len(line)
        elif p.phase != self.phase:
            click.echo(f"{self.name}: {p.phase} at t = {p.t_s:.2f} s", err=True)
        self.phase = p.phase

    def done(self) -> None:
        if self.tty and self.last_len:
            _echo_err("")


def one_line(text: object) -> str:
    """An error message as one line (click's messages may span several)."""
    return " ".join(str(text).split())


class _Main(click.Group):
    """The ``pamrig`` group: every error is one line and the exit codes are those of docs/cli.md.

    click prints a usage error as Usage / Try / blank / Error; pamrig prints
    ``Error: <what is wrong and what is allowed>`` (exit 2). Ctrl-C before a run has
    started exits 130; a closed stdout or stderr never turns into a traceback, nor into
    another exit status: the streams are guarded (:class:`pamrig.streams.Guarded`) while the command
    runs, so a write to a closed or broken one goes nowhere and the command goes on
    (click would otherwise end it at the first such write, with exit 1)."""

    def main(self, args=None, prog_name=None, **extra):
        extra.pop("standalone_mode", None)
        guarded = guard_streams()
        try:
            try:
                rv = super().main(args, prog_name=prog_name, standalone_mode=False, **extra)
            except click.UsageError as exc:
                cmd = exc.ctx.command_path if exc.ctx is not None else "pamrig"
                _echo_err(f"Error: {cmd}: {one_line(exc.format_message())}")
                sys.exit(2)
            except click.ClickException as exc:
                _echo_err(f"Error: {one_line(exc.format_message())}")
                sys.exit(exc.exit_code)
            except click.Abort as exc:
                if isinstance(exc.__context__, EOFError):
                    _echo_err("Error: no answer to the prompt (input closed); use --yes to skip the prompts")
                    sys.exit(1)
                _echo_err("interrupted")
                sys.exit(130)
            except KeyboardInterrupt:
                _echo_err("interrupted")
                sys.exit(130)
            sys.exit(rv if isinstance(rv, int) else 0)
        finally:
            restore_streams(guarded)


def _echo_err(line: str) -> None:
    """A line on stderr; nothing if stderr is gone (a closed pipe never fails a command)."""
    try:
        click.echo(line, err=True)
    except (OSError, ValueError):
        pass


def _echo_out(line: str) -> None:
    """A line on stdout; nothing if stdout is gone."""
    try:
        click.echo(line)
    except (OSError, ValueError):
        pass


@click.group(cls=_Main, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="pamrig")
def main() -> None:
    """Run, record and analyze experiments on the lab's pneumatic-muscle rigs.

    Without a configuration every command runs on the simulated rig:
    `pamrig run p7a15sp86` records runs/p7a15sp86v1.h5.
    """


@main.command(help=_run_help())
@click.argument("name")
@click.option("--backend", type=BACKEND_CHOICES, default=None,
              help="Override the configured backend (sim, daqmx, serial, or a plug-in's name: pamrig.backends).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder for the run file (default: runs/).")
@click.option("--config", "config", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="pamrig.toml to use.")
@click.option("--yes", is_flag=True, help="Skip the operator prompts on real hardware.")
@click.option("--realtime", is_flag=True, help="Simulated rig: deliver blocks at the DAQ's pace.")
@click.option("--seed", type=SEED, default=None, help="Seed of the simulated sensor noise (0 or more).")
@click.option("--params", "parameters", default=None,
              help=f"Simulated rig's parameter set: a shipped one, {shipped_listing()} (pamrig params list; "
                   f"the name default is the rig's default), or a .toml path.")
@click.option("--port", default=None, help="Serial backend: the board's port (e.g. /dev/ttyACM0).")
@click.option("--watch", is_flag=True, help="Start `pamrig watch` beside the run: a live page in the browser.")
@click.option("--no-browser", is_flag=True, help="With --watch: print the page's URL, do not open a browser.")
@kind_options
def run(name, backend, out_dir, config, yes, realtime, seed, parameters, port, watch, no_browser, **durations):
    if no_browser and not watch:
        raise click.UsageError("--no-browser: applies with --watch only (the live page's browser)")
    from .interrupts import deferred

    with deferred() as loading:   # h5py, numpy, the protocols: a Ctrl-C is acted on once they are in
        from .runner import InterruptedAfterRun, RunFailed, RunRequest, UsageProblem
        from .runner import run as run_experiment
        if watch:
            from .watch.launch import run_folder, start_watcher
    loading.check()

    request = RunRequest(name=name, backend=backend, out_dir=out_dir, config=config, yes=yes,
                         realtime=realtime, seed=seed, parameters=parameters, port=port,
                         durations={k: v for k, v in durations.items() if v is not None})
    progress = _Progress(name)

    def confirm(line: str) -> None:
        click.echo(line)
        click.prompt("press Enter when done", default="", show_default=False)

    if watch:
        start_watcher(run_folder(out_dir, config), open_browser=not no_browser,
                      echo=lambda m: click.echo("\n" + m, err=True))

    interrupted = False
    try:
        outcome = run_experiment(request, echo=lambda m: _echo_err("\n" + m),
                                 progress=progress, confirm=confirm)
    except InterruptedAfterRun as exc:   # Ctrl-C as the run closed: its file is closed all the same
        outcome, interrupted = exc.outcome, True
    except UsageProblem as exc:
        progress.done()
        raise click.UsageError(str(exc)) from None
    except RunFailed as exc:
        progress.done()
        _echo_err(f"Error: {one_line(exc)}")
        sys.exit(1)
    progress.done()
    sys.exit(_say_outcome(outcome, interrupted))


def _say_outcome(outcome, interrupted: bool) -> int:
    """The recorded run's file line, its note and its figures (with what the simulated rig is known
    to get wrong in them, on stderr); the exit status. A closed stdout or stderr changes nothing;
    after a Ctrl-C (or one now) the figures are left out."""
    _echo_out(f"{outcome.path}  ({outcome.status})")
    if outcome.message:
        _echo_err(f"{'Error' if outcome.status == 'failed' else 'Note'}: {one_line(outcome.message)}")
    if not interrupted and outcome.status != "failed":
        try:
            from .analyze import analyze_path, headline
            _echo_out(headline(analyze_path(outcome.path)))
            for note in outcome.notes if outcome.status == "complete" else ():
                _echo_err(f"note: {note}")   # what the simulated rig is known to get wrong in these figures
        except KeyboardInterrupt:
            interrupted = True
        except Exception as exc:  # the run is recorded; the figures are a bonus
            _echo_err(f"(no figures: {one_line(str(exc))})")
    if interrupted:
        _echo_err(f"interrupted; the run is recorded ({outcome.status}): `pamrig analyze {outcome.path}` "
                  f"gives its figures")
        return 130
    return outcome.exit_code


@main.command()
@click.argument("target", required=False, default=Path("runs"), type=click.Path(path_type=Path))
@click.option("--port", type=click.IntRange(0, 65535), default=8047, show_default=True,
              help="Port on 127.0.0.1; 0 picks a free one.")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to serve: the loopback address only (127.0.0.1 or localhost); others are refused.")
@click.option("--no-browser", is_flag=True, help="Print the URL only; do not open a browser.")
@click.option("--since", type=float, default=None, hidden=True,
              help="In a folder, follow only runs started at or after this epoch time.")
@click.option("--exit-with-parent", type=float, default=None, hidden=True,
              help="Stop this many seconds after stdin closes (used by `pamrig run --watch`).")
def watch(target, port, host, no_browser, since, exit_with_parent):
    """A live page of a run while it runs: TARGET is a run file, or a folder (default runs/).

    Given a folder, it follows the newest run in it, and the next one when it starts. It
    serves http://127.0.0.1:PORT/ (the URL is the first line printed) and the JSON
    endpoint /api/state; it only reads the run file (SWMR), so it cannot disturb a run.
    Ctrl-C stops it.
    """
    import errno

    from .watch.server import BindRefused, loopback, serve

    try:
        loopback(host)
    except BindRefused as exc:
        raise click.UsageError(str(exc)) from None
    if not target.exists() and since is None:
        raise click.UsageError(f"{target}: no such run file or folder")
    if target.is_file() and target.suffix != ".h5":
        raise click.UsageError(f"{target}: not a run file (.h5); give a run file or a folder of runs")
    from .inputs import input_problem
    why = input_problem(target) if target.exists() and not target.is_dir() else None
    if why is not None:   # a named pipe or a device: neither a run file nor a folder
        raise click.UsageError(f"{target}: {why}; give a run file or a folder of runs")
    try:
        serve(target, port, host=host, open_browser=not no_browser, since=since,
              exit_with_parent=exit_with_parent)
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise click.UsageError(f"--port {port}: the port is in use; --port 0 picks a free one") from None
        raise click.ClickException(f"the watcher could not serve on port {port}: {exc.strerror or exc}") from None


@main.command()
@click.argument("patterns", nargs=-1, required=True)
@click.option("-j", "--jobs", type=click.IntRange(1, 64), default=None,
              help="Runs at once on the simulated rig (default: the number of cores).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=Path("runs"),
              show_default=True, help="Folder for the run files and the campaign report.")
@click.option("--config", "config", type=click.Path(dir_okay=False, path_type=Path), default=None)
@click.option("--backend", type=BACKEND_CHOICES, default=None)
@click.option("--seed", type=SEED, default=None, help="Seed of the simulated sensor noise (the same for every run).")
@click.option("--params", "parameters", default=None, help="Simulated rig's parameter set.")
@click.option("--yes", is_flag=True, help="Skip the question before a large campaign, and the operator prompts.")
@click.option("--redo", default="failed,aborted", show_default=True,
              help="Which unfinished runs to redo: failed, aborted (also runs killed while running), "
                   "both (comma-separated) or none. Runs made another way are always redone.")
@click.option("--report/--no-report", default=True, show_default=True, help="Write the campaign report at the end.")
@click.option("--scheduler", default=None, metavar="local|tcp://HOST:PORT|FILE.json",
              help="Run on Dask workers: a local cluster of -j workers, a scheduler's address or "
                   "its scheduler file (needs pamrig[cluster]; docs/cluster.md).")
@kind_options
def sweep(patterns, jobs, out_dir, config, backend, seed, parameters, yes, redo, report, scheduler, **durations):
    """Run a grid of experiments, e.g. 'p{5..8}a05sp{43,57,71,86,100}' (quote it).

    A run is done when one of its files is complete and was made with the same seed,
    options and parameter set; the others are (re)done as --redo says (docs/cli.md,
    "Campaigns"). On the simulated rig the runs go to
    long-lived worker processes (-j of this PC, or Dask workers with --scheduler); on real
    hardware one after another, with the operator prompts.
    Ends with the campaign report of the folder (report.html and CSV tables).
    """
    import os

    from .sweep import sequential

    _interrupt_on_terminate()
    redo_set = _redo_choices(redo)
    given = {k: v for k, v in durations.items() if v is not None}
    campaign, chosen, cfg = _plan_sweep(patterns, out_dir, config, backend, seed, parameters, given, redo_set)
    if scheduler is not None:
        _check_scheduler(scheduler, chosen)
    todo = campaign.todo
    _echo_sweep_plan(campaign, redo_set, out_dir)
    if chosen == "sim":
        _echo_sweep_notes(campaign.todo, cfg)
    if len(todo) > LARGE_CAMPAIGN and not yes:
        _confirm_large(todo, given, chosen, jobs or os.cpu_count() or 1)
    progress = _SweepProgress()
    made = _make_folder(out_dir)
    failed: list = []
    if todo and chosen == "sim":
        try:
            failed = _sweep_on_workers(todo, out_dir, scheduler, jobs or os.cpu_count() or 1, config,
                                       dict(seed=seed, parameters=parameters, durations=given), progress)
        except _SetupError:   # no run started: a folder made for it goes again
            if made and not any(out_dir.iterdir()):
                out_dir.rmdir()
            raise
    elif todo:
        one = _RunHere(dict(backend=backend, out_dir=out_dir, config=config, yes=yes, seed=seed,
                            parameters=parameters, durations=given))
        failed = sequential(todo, one, progress)
    for name, code, message in failed:
        _echo_err(f"{name}: exit {code} {one_line(message)}")
    if report:
        _sweep_report(out_dir)
    if failed:
        sys.exit(1)


def _sweep_report(out_dir: Path) -> None:
    """The campaign report of the sweep's folder, or one line and exit 1 (e.g. the disk is
    full: the runs are recorded all the same)."""
    import matplotlib
    matplotlib.use("Agg")
    from .report import campaign_report
    try:
        path, csvs, skipped = campaign_report(out_dir, out_dir / "report.html")
    except OSError as exc:
        _echo_err(f"Error: cannot write the campaign report {out_dir / 'report.html'}: {exc.strerror or exc}")
        sys.exit(1)
    _echo_out(f"campaign report: {path}" + (f" ({len(skipped)} file(s) not read)" if skipped else ""))


def _make_folder(out_dir: Path) -> bool:
    """The campaign's folder, made if need be (True if it was), or one line and exit 1."""
    made = not out_dir.exists()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _echo_err(f"Error: cannot create the output folder {out_dir}: {exc.strerror or exc}")
        sys.exit(1)
    return made


def _confirm_large(todo, given: dict, chosen: str, jobs: int) -> None:
    """The question before a large campaign, with its disk and time; exit 1 unless answered yes."""
    from .sweep import estimate

    disk, seconds = estimate(todo, given, chosen, jobs)
    click.echo(f"{_runs(len(todo))}: about {disk / 1e9:.1f} GB of run files and {seconds / 60:.0f} min "
               f"({'in parallel' if chosen == 'sim' else 'one after another'})")
    if not click.confirm("go on?", default=False):
        _echo_err("nothing run (answer yes, or use --yes)")
        sys.exit(1)


def _check_scheduler(scheduler: str, backend: str = "sim") -> None:
    """A --scheduler that cannot be right, refused before anything is made: on a rig that is
    not simulated, not local, an address or a .json file, or a scheduler file that is missing
    or holds no address."""
    from .executors import ExecutorError, check_scheduler, scheduler_address

    if backend != "sim":
        raise click.UsageError(f"--scheduler runs simulated runs only; the backend is {backend}")
    try:
        if check_scheduler(scheduler) == "file":
            scheduler_address(Path(scheduler))
    except ExecutorError as exc:
        raise _SetupError(str(exc)) from None


def _interrupt_on_terminate() -> None:
    """SIGTERM or SIGHUP (the terminal gone) ends this command as a Ctrl-C does: the runs
    under way end with their files kept, and it exits 130 in one line."""
    import signal

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is not None:
            signal.signal(sig, interrupt)


def _redo_choices(redo: str) -> tuple[str, ...]:
    """The states of --redo, or one line saying which are allowed."""
    from .resume import REDO_CHOICES

    redo_set = tuple(r.strip() for r in redo.split(",") if r.strip() and r.strip() != "none")
    bad = [r for r in redo_set if r not in REDO_CHOICES]
    if bad:
        raise click.BadParameter(f"{bad[0]!r}; allowed: failed, aborted, failed,aborted or none", param_hint="--redo")
    return redo_set


def _plan_sweep(patterns, out_dir: Path, config, backend, seed, parameters, given: dict, redo_set: tuple):
    """The campaign (runs done, to do and kept), the backend it runs on and the configuration, or one line."""
    from .config import ConfigError, load_config
    from .resume import plan_runs
    from .runner import RunRequest, UsageProblem, check_backend_options, check_out_dir
    from .sweep import PatternError, campaign_wanted, names_of

    try:
        cfg = load_config(config)
        chosen = backend or cfg.backend
        names = names_of(list(patterns))
        _check_rigs(cfg, names)
        check_backend_options(chosen, RunRequest(name="", seed=seed, parameters=parameters, durations=given))
        if chosen == "serial" and not cfg.serial_port:
            raise UsageProblem(f"--backend serial: a sweep takes the board's port from pamrig.toml "
                               f"([serial] port = \"/dev/ttyACM0\"); {cfg.source} gives none")
        _check_options_apply(names, given)
        check_out_dir(out_dir)
        campaign = plan_runs(names, out_dir, campaign_wanted(cfg, chosen, seed, parameters, given), redo_set)
    except (PatternError, ConfigError, UsageProblem) as exc:
        raise click.UsageError(one_line(str(exc))) from None
    return campaign, chosen, cfg


def _check_options_apply(names: list[str], given: dict) -> None:
    """Each option given to a campaign is taken by one of its runs at least (each run takes
    those of its kind), or one line before any run."""
    from .kinds import kind_of, parse
    from .runner import UsageProblem

    kinds = {kind_of(parse(name)) for name in names}
    for key in given:
        if not any(key in {p.name for p in kind.options if p.option} for kind in kinds):
            titles = " and ".join(sorted({f"{kind.title.lower()}s" for kind in kinds}))
            raise UsageProblem(f"--{key.replace('_', '-')}: none of the campaign's runs takes it (it has {titles})")


def _check_rigs(cfg, names: list[str]) -> None:
    """Every run of a campaign fits the rig the configuration mounts, or one line before any run."""
    from .kinds import kind_of, parse
    from .runner import UsageProblem, mounted_rig

    for name in names:
        try:
            mounted_rig(cfg, kind_of(parse(name)), name)
        except UsageProblem as exc:
            raise click.UsageError(str(exc)) from None


def _runs(n: int) -> str:
    return f"{n} run" + ("" if n == 1 else "s")


def _echo_sweep_plan(campaign, redo_set: tuple, out_dir: Path) -> None:
    """What the sweep will do: the runs to do and why, those done, those kept as they are."""
    todo = campaign.todo
    if not todo:
        _echo_out(f"nothing to run: {_runs(len(campaign.done))} done, {_runs(len(campaign.kept))} kept as they are, "
                  f"in {out_dir}")
    else:
        counts = {k: len(campaign.redone(k)) for k in ("new", "failed", "aborted", "changed", "damaged")}
        detail = ", ".join(f"{v} {k}" for k, v in counts.items() if v)
        _echo_out(f"{_runs(len(todo))} to do ({detail}), {len(campaign.done)} done -> {out_dir}")
        redone = " and ".join(redo_set) if redo_set else "no failed or aborted"
        _echo_out(f"redoing {redone} runs (--redo to choose); a run made another way is always redone")
    for n, why in campaign.kept.items():
        _echo_err(f"kept: {n}: {why}")



def _echo_sweep_notes(todo: list[str], cfg) -> None:
    """Once for the sweep, on stderr: what the simulated rig is known to get wrong in its runs
    (a run on workers says nothing itself)."""
    from .runner import simulated_notes

    for note, names in simulated_notes(todo, cfg).items():
        which = ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")
        _echo_err(f"note: {which}: {note}")


class _SweepProgress:
    """``[3/20] p7a05sp86 done  (12.3 s)`` as each run ends."""

    def __init__(self) -> None:
        import time
        self.clock = time.monotonic
        self.t0 = self.clock()

    def __call__(self, done: int, total: int, name: str, code: int) -> None:
        state = {0: "done", 130: "interrupted", 2: "refused"}.get(code, "FAILED")
        _echo_out(f"[{done}/{total}] {name} {state}  ({self.clock() - self.t0:.1f} s)")


def _confirm(line: str) -> None:
    click.prompt(line + "  [Enter]", default="", show_default=False)


class _RunHere:
    """One run of a sweep in this process (real hardware: the operator is prompted); its exit code."""

    def __init__(self, request: dict):
        self.request = request

    def __call__(self, name: str) -> int:
        from .runner import RunFailed, RunRequest, UsageProblem
        from .runner import run as run_experiment
        from .sweep import taken_options

        click.echo(f"--- {name}")
        request: dict[str, Any] = {**self.request, "durations": taken_options(name, self.request["durations"])}
        try:
            outcome = run_experiment(RunRequest(name=name, **request), echo=lambda m: click.echo(m, err=True),
                                     confirm=_confirm)
        except UsageProblem as exc:
            click.echo(f"Error: {exc}", err=True)
            return 2
        except RunFailed as exc:
            click.echo(f"Error: {exc}", err=True)
            return 1
        return outcome.exit_code


class _SetupError(click.UsageError):
    """One line, exit 2 (``Error: pamrig CMD: ...``): the workers or their folder cannot be used."""


def _sweep_on_workers(names, out_dir, scheduler, jobs, config, options, progress):
    """Simulated runs on long-lived workers (pamrig.cluster); the failures."""
    from .cluster import open_executor, run_campaign
    from .config import find_config
    from .executors import ExecutorError
    from .runner import RunRequest

    found = find_config(config)
    template = RunRequest(name="", backend="sim", out_dir=out_dir.resolve(),
                          config=found.resolve() if found else None, **options)

    def say(message: str) -> None:
        click.echo(message, err=True)

    try:
        with open_executor(scheduler, jobs, out_dir.resolve(), say) as executor:
            if scheduler is not None:
                click.echo(f"on {executor.description}")
            results = run_campaign(names, template, executor, progress, say)
    except ExecutorError as exc:
        raise _SetupError(str(exc)) from None
    return [(r.name, r.code, r.message) for r in results if r.code != 0]


@main.command()
@click.argument("files", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="One JSON object per file, one per line.")
@click.option("--source", type=click.Choice(["tacho", "sim"]), default="tacho",
              help="Analyze the tacho signal (default) or a simulated run's true speed.")
@click.option("--peaks", is_flag=True,
              help="Also list the ring-down peaks (for computing by hand); with --json under \"peaks\".")
def analyze(files, as_json, source, peaks):
    """Figures of run files: damping, frequency, omega0, ripple, lambda, acceleration.

    A file that cannot be read is one line on stderr and the next file follows;
    the exit status is then 1."""
    import json

    from .analyze import analyze_run
    from .runfile import RunFile, RunFileError

    def one(path):
        with RunFile(path) as rf:
            if source == "sim" and not rf.has_sim:
                raise RunFileError(f"{path}: not a simulated run (no /sim group); use --source tacho")
            return analyze_run(rf, source=source)

    failed = False
    for path in files:
        fa = read_safely(path, one)
        if isinstance(fa, str):
            click.echo(f"Error: {fa}", err=True)
            failed = True
            continue
        if as_json:
            click.echo(json.dumps(fa.as_json(peaks=peaks)))
        else:
            _echo_analysis(fa, peaks)
    if failed:
        sys.exit(1)


def _echo_analysis(fa, peaks: bool) -> None:
    """One file's figures as ``pamrig analyze`` prints them (and its peaks with ``--peaks``)."""
    from .analyze import METRIC_KEYS

    click.echo(f"{fa.name}  ({fa.protocol}, {fa.status})")
    if fa.status == "running":
        click.echo("  status running: the file was not closed (a run still recording, or one killed on "
                   "the way); the figures are those of what it holds")
    for k in _figure_order(fa.protocol, METRIC_KEYS):
        v = fa.metrics.get(k)
        if v is not None:
            click.echo(f"  {k:<22} {v:.6g}" if isinstance(v, float) else f"  {k:<22} {v}")
        elif k in _kind_figures(fa.protocol):
            click.echo(f"  {k:<22} n/a: {fa.reasons.get(k, 'not found')}")
    for k, why in fa.reasons.items():
        if k not in METRIC_KEYS:
            click.echo(f"  {k:<22} {why}")
    if fa.detected:
        from .instants import describe_detected
        click.echo(f"  found in the signal (not in the file's events): {describe_detected(fa.detected)}")
    if peaks:
        for label, r in fa.details.items():
            if not len(getattr(r, "peak_times_s", ())):
                continue
            click.echo(f"  peaks of the {label} (t [s], speed - offset [rpm], used):")
            for t, v, u in zip(r.peak_times_s, r.peak_values, r.used):
                click.echo(f"    {t:9.5f}  {v:9.2f}  {'yes' if u else 'no'}")


@main.command("import")
@click.argument("src", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--name", "name", required=True, help="The experiment's name, e.g. p7a15sp86v3 or p8a40.")
@click.option("--channel", default=None, help="The channel to take (name, or number from 1) when the file has several.")
@click.option("--rate", "rate_hz", type=float, default=None, help="Sample rate [Hz], when the file does not say it.")
@click.option("--units", type=click.Choice(["V", "rpm"]), default=None,
              help="What the samples are, when the file does not say it (default V).")
@click.option("--rpm-per-volt", type=float, default=None, help=f"The tacho's constant [rpm/V] (default {RPM_PER_VOLT:g}).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=Path("runs"),
              show_default=True, help="Folder for the run file.")
def import_(src, name, channel, rate_hz, units, rpm_per_volt, out_dir):
    """Bring a recording (TDMS, LabVIEW LVM, MATLAB .mat, CSV) into a pamrig run file.

    The tacho signal is stored in volts with its rate and rpm_per_volt, the parameters
    come from NAME; channel, rate and units from the file where it says them. Then
    `pamrig analyze` finds the start, steady window and switch-off in the signal.
    """
    from .importers import ImportProblem, ImportWriteError, import_recording

    try:
        imp = import_recording(src, name, channel=channel, rate_hz=rate_hz, units=units,
                               rpm_per_volt=rpm_per_volt, out_dir=out_dir)
    except ImportProblem as exc:
        raise click.UsageError(str(exc)) from None
    except ImportWriteError as exc:   # what the OS refused (a read-only folder, a full disk): exit 1
        raise click.ClickException(str(exc)) from None
    click.echo(f"{imp.path}  ({imp.n_samples} samples of {imp.channel!r} at {imp.rate_hz:g} Hz "
               f"[{imp.rate_from}], {imp.units}, {imp.rpm_per_volt:g} rpm/V)")
    from .analyze import analyze_path, headline
    try:
        _echo_out(headline(analyze_path(imp.path)))
    except Exception as exc:  # the recording is imported; the figures are a bonus, as for a run
        _echo_err(f"(no figures: {one_line(str(exc))})")


@main.command()
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--to", "to", type=click.Choice(["mat", "csv"]), required=True, help="MATLAB .mat or CSV.")
@click.option("--out", "out", type=click.Path(), default=None,
              help="File (or folder, e.g. tables/) to write (default: beside the run file).")
@click.option("--mat-version", type=click.Choice(["5", "7.3"]), default=None,
              help="MATLAB file format (default: 5 up to 32 MB of signals, else 7.3).")
@click.option("--with-sim", is_flag=True, help="CSV: add a simulated run's true states as columns.")
def export(file, to, out, mat_version, with_sim):
    """Export a run FILE to MATLAB (.mat, for load) or CSV (signals, and events beside)."""
    from .export import ExportFailed, ExportProblem, export_run
    from .runfile import RunFileError

    into_folder = out is not None and out.endswith(("/", os.sep))   # a folder, as the trailing slash says
    try:
        written, what = export_run(file, to, Path(out) if out is not None else None, mat_version, with_sim,
                                   into_folder)
    except (ExportProblem, RunFileError) as exc:
        raise click.UsageError(str(exc)) from None
    except ExportFailed as exc:   # stopped on the way (a full disk): nothing left, exit 1
        _echo_err(f"Error: pamrig export: {one_line(str(exc))}")
        sys.exit(1)
    for p in written:
        click.echo(f"wrote {p}  ({what})")


def _kind_figures(protocol: str) -> list[str]:
    """The figures of a protocol's kind, in its order (none for a kind not registered)."""
    from .kinds import get
    kind = get(protocol)
    return list(kind.figures) if kind is not None else []


def _figure_order(protocol: str, keys: tuple[str, ...]) -> list[str]:
    """The kind's figures first, in its order, then any other key."""
    own = _kind_figures(protocol)
    return own + [k for k in keys if k not in own]


def read_safely(path, fn):
    """``fn(path)``, or the one line saying why the file could not be read (never a traceback)."""
    from .runfile import RunFileError
    from .validate import damaged
    try:
        return fn(path)
    except RunFileError as exc:
        return one_line(exc)
    except (OSError, RuntimeError, KeyError, ValueError, TypeError, IndexError) as exc:
        return one_line(damaged(path, f"{type(exc).__name__}: {exc}"))
    except MemoryError:
        return f"{path}: too large to read into memory"


def _output_file(output: Path | None, option: str, suffixes: tuple[str, ...], inputs=(),
                 force: bool = True) -> None:
    """Refuse, in one line (exit 2), an output file that could not be written or would lose
    something: its folder missing or not a folder, a folder in its place, a name that does not
    end in one of ``suffixes``, one of the command's ``inputs``, or a run file (a page or a
    table written over it would lose the recording, ``--force`` or not); an existing file only
    where ``force`` is False."""
    if output is None:
        return
    parent = output.parent if str(output.parent) else Path(".")
    if not parent.exists():
        raise click.UsageError(f"{option} {output}: the folder {parent} does not exist")
    if not parent.is_dir():
        raise click.UsageError(f"{option} {output}: {parent} is not a folder")
    if output.is_dir():
        raise click.UsageError(f"{option} {output}: is a folder; give a file name")
    if output.suffix.lower() not in suffixes:
        raise click.UsageError(f"{option} {output}: the file's name must end in {' or '.join(suffixes)}")
    if not output.exists():
        return
    from .inputs import input_problem
    why = input_problem(output)
    if why is not None:   # a named pipe or a device in the output's place
        raise click.UsageError(f"{option} {output}: {why}; give a file name")
    if any(Path(i).exists() and os.path.samefile(output, i) for i in inputs):
        raise click.UsageError(f"{option} {output}: is the command's own input; give another name")
    if _is_run_file(output):
        raise click.UsageError(f"{option} {output}: is a run file, and a recording is never written over; "
                               f"give another name")
    if not force:
        raise click.UsageError(f"{option} {output}: the file exists; give another name, or --force to replace it")


def _is_run_file(path: Path) -> bool:
    """Whether ``path`` is an HDF5 file (a run file, or a recording of another tool)."""
    from .validate import SIGNATURE
    try:
        with open(path, "rb") as fh:
            return fh.read(len(SIGNATURE)) == SIGNATURE
    except OSError:
        return False


#: what a page is saved as
HTML = (".html", ".htm")


def _write(output: Path, text: str) -> None:
    try:
        output.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise click.ClickException(f"cannot write {output}: {exc.strerror or exc}") from None


@main.command()
@click.argument("target", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="HTML file to write (default: beside the run file, or DIR/report.html).")
def report(target, output):
    """An HTML report of a run FILE, or a campaign report of every run file in a DIR.

    A damaged file is one line (in a DIR it is listed and left out); exit status 1."""
    _output_file(output, "-o", HTML, inputs=[target])
    import matplotlib
    matplotlib.use("Agg")
    from .report import campaign_report, file_report_html

    if target.is_dir():
        if not any(target.glob("*.h5")):
            raise click.UsageError(f"{target}: no run files (*.h5) in it: nothing to report; give a run "
                                   f"file or a folder of them")
        out = output or target / "report.html"
        try:
            path, csvs, skipped = campaign_report(target, out)
        except OSError as exc:
            raise click.ClickException(f"cannot write the report {out}: {exc.strerror or exc}") from None
        click.echo(f"wrote {path}" + "".join(f"\nwrote {c}" for c in csvs))
        for s in skipped:
            click.echo(f"Error: {s}", err=True)
        if skipped:
            sys.exit(1)
        return
    out = output or target.with_suffix(".html")
    page = read_safely(target, file_report_html)
    if isinstance(page, str) and not page.startswith("<!DOCTYPE"):
        click.echo(f"Error: {page}", err=True)
        sys.exit(1)
    _write(out, page)
    click.echo(f"wrote {out}")


@main.group()
def params():
    """The simulated rigs' parameter sets: list them, show one as TOML."""


@params.command("list")
def params_list():
    """The shipped parameter sets (usable as --params NAME)."""
    from sim_backend.params import load_set, shipped_sets

    for rig, name in shipped_sets():
        ps = load_set(name, rig)
        click.echo(f"{rig:<6} {name:<10} {ps.description}")


@params.command("show")
@click.argument("name_or_file")
@click.option("--rig", type=click.Choice(["motor", "arm"]), default=None,
              help="Whose shipped set NAME is (default: the motor's, else the arm's).")
def params_show(name_or_file, rig):
    """The full TOML of a parameter set NAME or FILE, each value with its provenance and bounds.

    Start your own set with: pamrig params show lab > mine.toml (then --params mine.toml).
    A NAME that more than one rig ships (default) is the motor's unless --rig says otherwise;
    which one is shown is said on stderr.
    """
    from sim_backend.params import ParameterError, load_set, resolve_set_name, rigs_with_set

    try:
        ps = load_set(name_or_file, rig)
    except ParameterError as exc:
        raise click.UsageError(str(exc)) from None
    others = [r for r in rigs_with_set(name_or_file) if r != ps.rig] if rig is None else []
    if others and not Path(name_or_file).is_file():
        elsewhere = ", ".join(f"the {r}'s {resolve_set_name(r, name_or_file)}: --rig {r}" for r in others)
        click.echo(f"pamrig params show: {name_or_file} is the {ps.rig}'s {resolve_set_name(ps.rig, name_or_file)} "
                   f"set ({elsewhere})", err=True)
    click.echo(ps.to_toml(), nl=False)


def _motor_set(parameters: str | None):
    """The motor parameter set of --params (default: the one pamrig run uses), or a UsageError."""
    from sim_backend.params import ParameterError, load_set

    from .config import Config
    try:
        return load_set(parameters or Config().sim_parameters, "motor")
    except ParameterError as exc:
        raise click.UsageError(f"--params: {exc}") from None


@main.command()
@click.argument("targets", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--params", "parameters", default=None,
              help="Parameter set to start from: a name or a .toml path (default: the one pamrig run uses).")
@click.option("--free", default=None,
              help="Comma-separated keys to fit, e.g. losses.viscous_n_m_s_per_rad, each may narrow its bounds "
                   "for the fit: KEY=LOW..HIGH (default: the declared list for the starting set's throttle "
                   "model).")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=Path("calibrated.toml"),
              show_default=True, help="Parameter file to write (.toml).")
@click.option("--json", "as_json", is_flag=True, help="Print the result as one JSON object.")
@click.option("--report", "report_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write an HTML page of the calibration.")
@click.option("-j", "--jobs", type=click.IntRange(1, 64), default=None,
              help="Simulations at once, in separate processes (default: the number of cores).")
@click.option("--scheduler", default=None, metavar="local|tcp://HOST:PORT|FILE.json",
              help="Simulate on Dask workers, as pamrig sweep does (needs pamrig[cluster]; docs/cluster.md).")
@click.option("--force", is_flag=True, help="Replace --out and --report if they exist.")
def calibrate(targets, parameters, free, out, as_json, report_path, jobs, scheduler, force):
    """Fit the simulated motor's parameters to measured figures (system identification).

    TARGETS are run files (their figures as pamrig analyze computes them) and/or tables
    in CSV name,key,value[,weight] (e.g. p7a20,frequency_hz,14.6). Writes a parameter
    file usable wherever --params is. Exit status: 0 converged, 1 not converged (the
    file is written and says so), 2 bad input (nothing written).
    """
    import shlex
    from datetime import datetime, timezone

    from . import calibrate as cal

    base = _motor_set(parameters)
    _output_file(out, "--out", (".toml",), targets, force)
    _output_file(report_path, "--report", HTML, targets, force)
    try:
        target_list = cal.read_targets(list(targets))
        keys = [k.strip() for k in free.split(",")] if free is not None else cal.default_free(base.values)
        free_specs = cal.free_specs(keys, base.values)
        for spec in free_specs:   # each start inside its fit's bounds
            cal.Free.of(spec, float(getattr(base.values, spec.key)))
    except cal.CalibrationInput as exc:
        raise click.UsageError(str(exc)) from None
    say = lambda line: click.echo(line, err=True)  # noqa: E731
    executor = _calibration_executor(jobs, scheduler, say)
    n_exp = len({t.setup for t in target_list})
    say(f"calibrate: {len(target_list)} figures of {n_exp} experiments, {len(free_specs)} free "
        f"parameters, from the {base.name} set, on {executor.description}")
    try:
        result = cal.calibrate(target_list, base.values, free_specs, executor, progress=say)
    finally:
        executor.close()
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    command = "pamrig calibrate " + shlex.join(sys.argv[2:] if sys.argv[1:2] == ["calibrate"] else
                                              [str(t) for t in targets])
    new_set = cal.calibrated_set(result, base, out, command, when)
    out.write_text(new_set.to_toml(), encoding="utf-8")
    for line in result.errors:
        click.echo(f"note: a simulation failed: {line}", err=True)
    if report_path is not None:
        import matplotlib
        matplotlib.use("Agg")
        report_path.write_text(cal.report_html(result, out, command), encoding="utf-8")
    _echo_calibration(result, out, report_path, as_json)
    sys.exit(0 if result.converged else 1)


def _calibration_executor(jobs: int | None, scheduler: str | None, say):
    """Where the fit's simulations run (-j, --scheduler), or one line saying why they cannot."""
    import os

    from .calibrate import make_executor
    from .executors import ExecutorError

    if scheduler is not None:
        _check_scheduler(scheduler)
    try:
        return make_executor(jobs or os.cpu_count() or 1, scheduler, say)
    except ExecutorError as exc:
        raise _SetupError(str(exc)) from None


def _echo_calibration(result, out: Path, report_path: Path | None, as_json: bool) -> None:
    """The calibration's result on stdout: one JSON object, or the before/after table."""
    import json

    from .calibrate import table_lines

    if as_json:
        click.echo(json.dumps(result.as_json()))
        return
    for line in table_lines(result):
        click.echo(line)
    state = "converged" if result.converged else f"NOT CONVERGED: {result.message}"
    click.echo(f"\n{state}; cost {result.cost_before:.4g} -> {result.cost_after:.4g}; "
               f"{result.simulations} simulations in {result.wall_s:.1f} s")
    click.echo(f"wrote {out}" + (f"\nwrote {report_path}" if report_path else ""))


@main.command()
@click.argument("measured", type=click.Path(path_type=Path))
@click.option("--params", "parameters", default=None,
              help="The twin's parameter set: a name or a .toml path (default: the one pamrig run uses).")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write an HTML page with the figures and the speed overlaid.")
@click.option("--json", "as_json", is_flag=True, help="Print the comparison as one JSON object.")
def compare(measured, parameters, output, as_json):
    """A measured motor run beside its simulated twin: same experiment, settings and timing.

    Every figure measured, simulated and their relative error; with -o, overlay plots of
    the speed over the whole run and per phase.
    """
    import json

    from .compare import compare_html, compare_run, text_lines
    from .runfile import RunFile
    from .twin import SetupError

    ps = _motor_set(parameters)
    _output_file(output, "-o", HTML, inputs=[measured])   # a page made again from the files: replaced

    def one(path):
        with RunFile(path) as run:
            try:
                c = compare_run(run, ps)
            except SetupError as exc:   # the file says too little to set the twin up
                raise click.UsageError(str(exc)) from None
            if output is not None:
                import matplotlib
                matplotlib.use("Agg")
                page = compare_html(path, run, c)
        if output is not None:
            _write(output, page)
        return c
    c = read_safely(measured, one)
    if isinstance(c, str):   # the file cannot be read: one line, exit 1 (as analyze and report)
        _echo_err(f"Error: {c}")
        sys.exit(1)
    if as_json:
        click.echo(json.dumps(c.as_json()))
    else:
        for line in text_lines(c):
            click.echo(line)
        if output is not None:
            click.echo(f"wrote {output}")


def _emulated_rig(name: str, config: str | None):
    """The rig NAME runs on under the configuration (the motor it mounts), and its protocol."""
    from .config import ConfigError, load_config
    from .kinds import kind_of
    from .runner import UsageProblem, build_experiment, mounted_rig, prepare_name

    try:
        parsed = prepare_name(name)
        rig = mounted_rig(load_config(config), kind_of(parsed), name)
        _, _, exp = build_experiment(parsed, {}, rig)
    except (UsageProblem, ConfigError) as exc:
        raise click.UsageError(str(exc)) from None
    return rig, exp


@main.command()
@click.argument("name", required=False, default="p7a15sp86")
@click.option("--seed", type=SEED, default=None, help="Seed of the simulated sensor noise (0 or more).")
@click.option("--params", "parameters", default=None, help="The simulated motor's parameter set.")
@click.option("--fault", default=None,
              help="Misbehave once, for testing the link: garbage, truncate, stall, vanish or gap.")
@click.option("--emulator", default="sim", show_default=True,
              help="The emulator (built-in: sim; plug-ins register under pamrig.emulators).")
@click.option("--config", type=click.Path(dir_okay=False), default=None,
              help="pamrig.toml whose motor ([motor] or [motor-2v]) the board drives (default: as pamrig run finds it).")
@click.option("--board-version", type=click.IntRange(1, 2), default=2, show_default=True,
              help="The protocol version the board speaks (1: a board without encoder and commutation).")
def emulate(name, seed, parameters, fault, emulator, config, board_version):
    """Emulate a pamrig serial board on a pseudo-terminal, driving the simulated rig.

    NAME sets up the emulated rig as the operator would for that experiment (pressure,
    throttle, half-disc; default p7a15sp86), on the motor the configuration mounts.
    Then, in another terminal:
    pamrig run NAME --backend serial --port PORT --yes
    """
    import time

    from drivers.errors import DriverError
    from drivers.registry import open_emulator

    rig, exp = _emulated_rig(name, config)
    if parameters is not None:   # refused now, not at the first client
        from sim_backend.params import ParameterError, load_set
        try:
            load_set(parameters, "arm" if rig == "arm" else "motor")   # both motors take the motor's sets
        except ParameterError as exc:
            raise click.BadParameter(str(exc), param_hint="--params") from None
    extra = {"version": board_version} if board_version != 2 else {}
    try:
        emu = open_emulator(emulator, rig, settings=exp.manual_settings(), parameters=parameters,
                            seed=seed, fault=fault, **extra)
    except (DriverError, ValueError) as exc:
        raise click.UsageError(str(exc)) from None
    emu.start()
    click.echo(f"emulated pamrig board ({rig}, protocol version {board_version}, set up for {name}) on {emu.port}")
    click.echo(f"run: pamrig run {name} --backend serial --port {emu.port} --yes    (Ctrl-C here to stop)")
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()


@main.command()
def devices():
    """List the NI-DAQmx devices this PC sees, or say why there are none."""
    from drivers.daqmx import list_devices

    from drivers.errors import DriverError
    try:
        found = list_devices()
    except DriverError as exc:
        click.echo(f"No NI-DAQmx devices: {exc}")
        return
    if not found:
        click.echo("No NI-DAQmx devices found (is the USB-6009 plugged in?).")
    for line in found:
        click.echo(line)


@main.command()
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=Path("pamrig.toml"),
              show_default=True)
@click.option("--force", is_flag=True, help="Replace an existing file.")
@click.option("--rig", type=click.Choice(["motor", "motor-2v", "arm"]), default="motor", show_default=True,
              help="The rig it wires: the 5/2 motor, the two-valve motor (serial board), or the arm.")
def init(output, force, rig):
    """Write a commented pamrig.toml for the rig PC."""
    from .config import template
    _output_file(output, "-o", (".toml",), force=force)
    _write(output, template(rig))
    click.echo(f"wrote {output} ({rig})")


if __name__ == "__main__":  # pragma: no cover
    main()
