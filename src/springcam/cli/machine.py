"""``springcam stream``, ``springcam frame``, ``springcam cut``: run G-code on a GRBL laser.

``--port`` takes a device (``/dev/ttyUSB0``, ``COM3``) or a pyserial URL; ``grblsim://``
is a simulated GRBL (``grblsim://?speed=50``). The machine layer is imported inside the
commands so ``springcam --help`` does not load pyserial.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from springcam.cli.common import (
    Verbose,
    app,
    console,
    err_console,
    handle_errors,
    ranged_option,
    setup_logging,
)
from springcam.errors import InputError

Port = Annotated[
    str,
    typer.Option("--port", "-p", help="Serial device or URL: /dev/ttyUSB0, COM3, grblsim://"),
]
MachineOpt = Annotated[
    str, typer.Option("--machine", "-m", help="Machine the G-code was made for (name or .toml).")
]
Yes = Annotated[bool, typer.Option("--yes", "-y", help="Do not ask; assume yes to every question.")]

GCODE_SUFFIXES = {".gcode", ".nc", ".ngc", ".gc", ".g"}
MESH_SUFFIXES = {".obj", ".stl", ".ply", ".off", ".glb", ".gltf", ".3mf"}


def _clock(seconds: float | None) -> str:
    if seconds is None:
        return "-:--"
    seconds = max(0.0, seconds)
    h, rest = divmod(int(round(seconds)), 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def _estimate(job, machine):
    """Simulated run of a job (``SimResult``: GRBL planner and serial line), or None."""
    from springcam.machine.planner import simulate

    try:
        return simulate([jl.text for jl in job.lines], machine) if job.lines else None
    except Exception:  # noqa: BLE001 (an estimate must never stop a job)
        return None


def _expected(sim) -> float | None:
    """The time a user is shown: ``expected_s``, the slower of planner and serial line."""
    return None if sim is None else sim.expected_s


def _bound(sim) -> str:
    """Which limit sets the time: "planner" or "serial line" (``simulate --json``'s
    ``time_s`` against ``serial_s``)."""
    return "serial line" if sim.serial_s > sim.time_s else "planner"


class _Display:
    """A rich progress bar fed by ``stream.Progress`` (lines, %, elapsed, remaining, state)."""

    def __init__(self, job, estimate_s: float | None, title: str, bound: str = ""):
        import numpy as np
        from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn

        self.job = job
        self.estimate_s = estimate_s
        cum = np.cumsum(job.move_len) if job.move_len.size else np.zeros(0)
        self._cum, self._total_len = cum, float(cum[-1]) if cum.size else 0.0
        self._np = np
        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TaskProgressColumn(),
            TextColumn("{task.completed:>6.0f}/{task.total:.0f} lines"),
            TextColumn(
                "elapsed {task.fields[elapsed]} · left {task.fields[left]}"
                + (f" ({bound}-bound)" if bound else "")
            ),
            TextColumn("[cyan]{task.fields[state]}"),
            console=err_console,
            transient=False,
        )
        self.task = self.progress.add_task(
            title, total=len(job.lines), elapsed="0:00", left=_clock(estimate_s), state="…"
        )
        self._last = 0.0

    def _left(self, line: int, elapsed: float) -> float | None:
        if self.estimate_s is None:
            return None
        if self._total_len > 0:
            k = int(self._np.searchsorted(self.job.move_line, line, side="right"))
            done = float(self._cum[k - 1]) / self._total_len if k > 0 else 0.0
        else:
            done = line / max(self.job.total_lines, 1)
        return self.estimate_s * (1.0 - done)

    def __call__(self, p) -> None:
        now = time.monotonic()
        if now - self._last < 0.1 and p.acked < p.total:
            return
        self._last = now
        st = p.status
        state = "?"
        if st is not None:
            pos = st.mpos or st.wpos
            state = st.label + (f" X{pos[0]:.1f} Y{pos[1]:.1f}" if pos else "")
        self.progress.update(
            self.task,
            completed=p.acked,
            elapsed=_clock(p.elapsed_s),
            left=_clock(self._left(p.line, p.elapsed_s)),
            state=state,
        )

    def __enter__(self):
        self.progress.start()
        return self

    def __exit__(self, *exc):
        self.progress.stop()


def _on_hold(conn, *, yes: bool):
    """``on_hold`` for the CLI: say what happened and how to go on; Enter sends ``~``.

    An M0 with ``--yes`` resumes at once (yes to every question); a door or a feed hold
    from the machine always waits for the operator.
    """
    import threading

    from springcam.machine.grbl import Realtime

    def wait_enter() -> None:
        try:
            input()
        except (EOFError, OSError, ValueError):  # no terminal: the machine's button resumes
            return
        try:
            if conn.status is not None and conn.status.state in ("Hold", "Door"):
                conn.realtime(Realtime.CYCLE_START)
        except Exception:  # noqa: BLE001 (the streamer reports a lost link itself)
            pass

    def on_hold(event) -> bool:
        err_console.print(f"[yellow]{event.message}[/]")
        if event.kind == "pause" and yes:
            err_console.print("  --yes: resuming (sending '~')")
            return True
        threading.Thread(target=wait_enter, name="resume-on-enter", daemon=True).start()
        return False

    return on_hold


def _stream_one(
    port, conn, job, machine, *, send_response: bool, title: str, resume_file=True, yes=False,
    port_name: str = "", resuming: Path | None = None,
):  # fmt: skip
    from springcam.machine import stream

    stream.check_machine(conn.settings(), machine, job)  # refuse before showing progress
    sim = _estimate(job, machine)
    estimate = _expected(sim)
    if sim is not None and sim.pauses:
        err_console.print(
            f"[yellow]the job pauses {len(sim.pauses)} time(s) at M0 (line "
            f"{', '.join(map(str, sim.pauses))}): GRBL waits there for cycle start[/]"
        )
    display = _Display(job, estimate, title, _bound(sim) if sim is not None else "")
    resume = None
    if resume_file and job.source:
        earlier = [p for p in stream.pending_resumes(job.source) if p != resuming]
        resume = stream.resume_path_for(job.source, port_name or "port", resuming=resuming)
        if earlier:
            err_console.print(
                f"[yellow]kept from an earlier stopped run: {', '.join(map(str, earlier))}[/] "
                "(resume with --resume FILE; delete a file to discard it)",
                soft_wrap=True,  # paths stay whole, to copy
            )
    with display:
        result = stream.stream_job(
            port,
            job,
            machine,
            send_response=send_response,
            on_progress=display,
            resume_path=resume,
            connection=conn,
            check=False,
            on_hold=_on_hold(conn, yes=yes),
        )
    est = f" (simulated {_clock(estimate)}, {_bound(sim)}-bound)" if estimate is not None else ""
    console.print(
        f"[green]done[/]: {title}, {result.lines_sent} lines in {_clock(result.elapsed_s)}{est}"
    )
    return result


def _confirm_position(start_line: int, yes: bool, position_lost: bool = False) -> None:
    note = " The controller reported a lost position: re-home it ($H)." if position_lost else ""
    err_console.print(
        f"[yellow]Resuming at line {start_line}[/]: the head must be where the job left it "
        f"and the sheet must not have moved. Re-home the machine ($H) or check the position "
        f"first.{note}"
    )
    if not yes and not typer.confirm("Homed or position confirmed, continue?", default=False):
        raise typer.Exit(1)


def _open(port_name: str, machine):
    from springcam.machine.port import open_port
    from springcam.machine.stream import start_session

    port = open_port(port_name, baud=machine.baud)
    try:
        conn = start_session(port, machine)
    except BaseException:
        port.close()
        raise
    return port, conn


def _close(port, conn) -> None:
    conn.close()
    port.close()


@app.command("stream")
@handle_errors
def stream_cmd(
    file: Annotated[Path | None, typer.Argument(help="G-code file to run.")] = None,
    port: Port = "",
    machine: MachineOpt = "grbl",
    send_response: Annotated[
        bool, typer.Option("--send-response", help="Wait for each ok (slow, for poor links).")
    ] = False,
    start_line: Annotated[
        int | None, ranged_option("start_line", "--start-line", help="Start at this file line (resume).")
    ] = None,
    resume: Annotated[
        Path | None, typer.Option("--resume", help="Resume file written by a stopped run.")
    ] = None,
    yes: Yes = False,
    verbose: Verbose = False,
) -> None:
    """Stream a G-code file to a GRBL laser with character counting, safely."""
    from springcam import params
    from springcam.machine import stream

    setup_logging(verbose)
    mach = params.load_machine(machine)
    position_lost = False
    if resume is not None:
        info = stream.read_resume(resume)
        if file is not None and Path(file).resolve() != Path(info.gcode).resolve():
            raise InputError(f"resume file {resume} belongs to {info.gcode}, not {file}")
        file = Path(info.gcode)
        if start_line is None:
            start_line = info.resume_line
        position_lost = info.position_lost
    if file is None:
        raise InputError("give a G-code FILE (or --resume FILE.resume.json)")
    if not port:
        raise InputError("give --port (e.g. /dev/ttyUSB0, COM3, grblsim://)")
    job = stream.load_job(file, mach, start_line=start_line or 1)
    if resume is not None and info.sha256 and info.sha256 != job.sha256:
        raise InputError(f"{file} changed since the resume file was written; resume by hand")
    if (start_line or 1) > 1:
        _confirm_position(start_line, yes, position_lost)
    p, conn = _open(port, mach)
    try:
        _stream_one(p, conn, job, mach, send_response=send_response, title=Path(file).name,
                    yes=yes, port_name=port, resuming=resume)  # fmt: skip
    finally:
        _close(p, conn)


@app.command("frame")
@handle_errors
def frame_cmd(
    file: Annotated[Path, typer.Argument(help="G-code file whose cut area to trace.")],
    port: Port = "",
    machine: MachineOpt = "grbl",
    power: Annotated[
        float, ranged_option("frame_power_pct", "--power", help="Laser power in % of S max (0 = laser off).")
    ] = 0.0,
    feed: Annotated[float, ranged_option("frame_feed_mm_min", "--feed", help="Tracing speed, mm/min.")] = 3000.0,
    verbose: Verbose = False,
) -> None:
    """Trace the bounding box of a job's cuts (laser off, or at a stated low power)."""
    from springcam import params
    from springcam.machine import stream

    setup_logging(verbose)
    if not port:
        raise InputError("give --port (e.g. /dev/ttyUSB0, COM3, grblsim://)")
    mach = params.load_machine(machine)
    job = stream.load_job(file, mach)
    p, conn = _open(port, mach)
    try:
        _frame(p, conn, job, mach, power=power, feed=feed)
    finally:
        _close(p, conn)


def _frame(port, conn, job, machine, *, power: float, feed: float) -> None:
    from springcam.machine import stream

    lines = stream.frame_lines(job, machine, power_pct=power, feed_mm_min=feed)
    fjob = stream.prepare_job(lines, machine, source="")
    (x0, y0), (x1, y1) = job.burn_bounds_mm or job.bounds_mm
    how = "laser off" if power <= 0 else f"laser at {power:g} %"
    console.print(f"frame: X {x0:.1f}…{x1:.1f}  Y {y0:.1f}…{y1:.1f} mm ({how})")
    stream.stream_job(port, fjob, machine, connection=conn)


def _sheets(path: Path) -> list[Path]:
    if path.is_dir():
        found = sorted((path / "sheets").glob("*.gcode")) or sorted(path.glob("*.gcode"))
        if not found:
            raise InputError(f"{path} has no sheets/*.gcode; give a plan folder or a .gcode file")
        return found
    if not path.exists():
        raise InputError(f"{path} not found; give a .gcode file or a plan folder")
    suffix = path.suffix.lower()
    if suffix in GCODE_SUFFIXES:
        return [path]
    raise InputError(f"{path}: expected a .gcode file or a plan folder with sheets/*.gcode")


def _can_write(folder: Path) -> bool:
    """Whether files can be created in ``folder``: ``os.access`` and a real probe file
    (``os.access`` says yes on read-only mounts, and to root everywhere)."""
    import os
    import tempfile

    if not os.access(folder, os.W_OK | os.X_OK):
        return False
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".springcam-probe-"):
            pass
    except OSError:
        return False
    return True


def plan_folder(mesh: Path, out: Path | None) -> tuple[Path, str]:
    """Where ``cut MESH`` writes its plan, and a note when that is not the default.

    ``--out`` wins; else ``<mesh>-plan`` next to the mesh; when that folder cannot be
    written (a network share, a USB stick, a packaged example), ``<mesh>-plan`` in the
    current working directory. InputError when neither can be written.
    """
    if out is not None:
        return out, ""
    default = mesh.with_name(f"{mesh.stem}-plan")
    where = default if default.is_dir() else mesh.parent
    if _can_write(where):
        return default, ""
    fallback = Path.cwd() / f"{mesh.stem}-plan"
    if fallback.resolve() != default.resolve() and _can_write(
        fallback if fallback.is_dir() else fallback.parent
    ):
        return fallback, f"{where} is not writable: the plan goes to {fallback}/ instead"
    raise InputError(
        f"cannot write the plan next to {mesh} ({where} is not writable) nor in the current "
        "folder; give --out FOLDER somewhere writable"
    )


def _plan_mesh(mesh: Path, out: Path | None, *, machine: str, **options) -> Path:
    """Plan a mesh into a folder (the whole pipeline) and return the folder to cut."""
    from springcam import pipeline
    from springcam.cli.progress import stage_progress

    if not mesh.exists():
        raise InputError(f"{mesh} not found; give an existing mesh, plan folder or .gcode file")
    folder, note = plan_folder(mesh, out)
    if note:
        console.print(f"[yellow]{note}[/]", soft_wrap=True)
    kwargs = {
        "height_mm": options.pop("height"),
        "cones": options.pop("cones"),
        "slices": options.pop("slices"),
    }
    kwargs = {k: v for k, v in kwargs.items() if v is not None}
    spring_profile = options.pop("spring_profile")
    holder_profile = options.pop("holder_profile") or spring_profile
    console.print(f"planning [bold]{mesh.name}[/] into {folder}/ …")
    with stage_progress(True) as reporter:
        result = pipeline.plan(
            mesh, out_dir=folder, stages=pipeline.Stages(reporter=reporter),
            spring_profile=spring_profile, holder_profile=holder_profile, machine=machine,
            **kwargs,
        )
    parts = result.summary.get("parts", {})
    console.print(
        f"plan: {parts.get('spring', 0)} strips, {parts.get('holder', 0)} holder pieces, "
        f"{len(result.summary.get('sheets', []))} sheet(s) → {folder}/"
    )
    return folder


@app.command("cut")
@handle_errors
def cut_cmd(
    input: Annotated[
        Path, typer.Argument(help="A mesh (planned first), a plan folder, or a .gcode file.")
    ],
    machine: MachineOpt = "grbl",
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="Plan folder for a mesh input (default: <mesh>-plan)."),
    ] = None,
    height: Annotated[
        float | None, ranged_option("height_mm", "--height", help="Mesh input: spring height along its axis, mm.")
    ] = None,
    cones: Annotated[
        int | None, ranged_option("cones", "--cones", "-K", help="Mesh input: most generalized cones.")
    ] = None,
    slices: Annotated[
        int | None, ranged_option("slices", "--slices", "-L", help="Mesh input: slice planes.")
    ] = None,
    spring_profile: Annotated[
        str | None, typer.Option("--spring-profile", help="Mesh input: material of the springs.")
    ] = None,
    holder_profile: Annotated[
        str | None, typer.Option("--holder-profile", help="Mesh input: material of the holders.")
    ] = None,
    port: Port = "",
    yes: Yes = False,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="Print simulated times; touch no port.")
    ] = False,
    send_response: Annotated[bool, typer.Option("--send-response")] = False,
    verbose: Verbose = False,
) -> None:
    """Cut every sheet of a plan: say what to load, offer the frame, confirm, stream."""
    from rich.table import Table

    from springcam import params
    from springcam.machine import stream

    setup_logging(verbose)
    mach = params.load_machine(machine)
    if input.suffix.lower() in MESH_SUFFIXES and not input.is_dir():
        input = _plan_mesh(
            input, out, machine=machine, height=height, cones=cones, slices=slices,
            spring_profile=spring_profile, holder_profile=holder_profile,
        )
    files = _sheets(input)
    jobs = [stream.load_job(f, mach) for f in files]
    if dry_run:
        table = Table(
            title=f"{len(jobs)} sheet(s) on {mach.name} (simulated GRBL planner and serial line)"
        )
        for col in ("sheet", "material", "lines", "time", "limited by"):
            table.add_column(col)
        total = 0.0
        for f, job in zip(files, jobs, strict=True):
            sim = _estimate(job, mach)
            t = _expected(sim) or 0.0
            total += t
            table.add_row(f.name, job.header.get("material", "?"), str(len(job.lines)), _clock(t),
                          _bound(sim) if sim is not None else "?")  # fmt: skip
        table.add_row("total", "", str(sum(len(j.lines) for j in jobs)), _clock(total), "")
        console.print(table)
        return
    if not port:
        raise InputError("give --port (e.g. /dev/ttyUSB0, COM3, grblsim://), or --dry-run")
    p, conn = _open(port, mach)
    try:
        for k, (f, job) in enumerate(zip(files, jobs, strict=True), 1):
            material = job.header.get("material", "the material it was planned for")
            sheet = job.header.get("sheet", f.stem)
            console.print(f"[bold]sheet {k}/{len(jobs)}[/]: {sheet}")
            console.print(f"  load: [bold]{material}[/]")
            if not yes:
                if typer.confirm("  trace the frame first (laser off)?", default=True):
                    _frame(p, conn, job, mach, power=0.0, feed=3000.0)
                if not typer.confirm("  sheet loaded and in place — start cutting?", default=False):
                    console.print("  stopped before this sheet; nothing cut")
                    raise typer.Exit(1)
            _stream_one(p, conn, job, mach, send_response=send_response, title=f.name, yes=yes,
                        port_name=port)  # fmt: skip
    finally:
        _close(p, conn)
