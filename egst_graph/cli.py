"""The ``egst`` command line: a thin typer layer over the library (imports stay inside commands).

Every command that writes checks its output folder before any work, even before its heavy
imports (``check_run_dir`` / ``check_writable``), turns bad input and unwritable outputs into one line (exit 2, never a
traceback), and stops cleanly on Ctrl-C or SIGTERM: what was computed is written, run.json
says ``interrupted``, and the exit code is the signal's (130, 143).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="EGST-Graph: ultrasonic SLAM.",
    context_settings={"show_default": True},
)


def _example(*lines: str) -> str:
    """A command's --help epilog: how it is called."""
    return "Example:\n\n" + "\n\n".join(f"  {line}" for line in lines)


def _flag(default: bool | None, decls: str, help: str, show_default: str | bool = True) -> Any:
    """A boolean switch shown as ``--x/--no-x``, without typer's ``<bool>`` value label."""
    return typer.Option(default, decls, help=help, metavar="", show_default=show_default)


def _odometry_option() -> Any:
    return typer.Option(
        None,
        "--odometry",
        help="odometry sources, a comma list of learned, wheel (/odom), imu (/imu's gyro)",
        show_default="every source the recording has, learned included",
    )


def _force() -> Any:
    return _flag(False, "--force/--no-force", "replace the run already in --out (clears it first)")


def _print_version(value: bool) -> None:
    if value:
        from egst_graph import __version__

        typer.echo(__version__)
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(
        False,
        "--version",
        callback=_print_version,
        is_eager=True,
        metavar="",
        show_default=False,
        help="print the version and exit",
    ),
) -> None:
    """EGST-Graph: ultrasonic SLAM (simulate, train, map, evaluate, live)."""


def fail(message: str) -> None:
    """Print a clear error for the user and exit 2: no traceback for bad input."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def _os_message(err: OSError, out: str | None) -> str:
    """One line for an OSError: the file it names, else the output folder (a full disk mid-write
    names no file), else its own message (the project's OSErrors carry the path in it)."""
    if err.filename:
        return f"{err.filename}: {err.strerror or err}"
    if err.strerror and out:
        return f"{out}: {err.strerror}"
    return str(err)


@contextmanager
def user_errors(out: str | None = None) -> Iterator[None]:
    """Bad input (ValueError: config, bag, model, geometry) and OSErrors (no such file, a full or
    read-only disk, a missing serial port) as one line and exit 2; a hard abort (a second Ctrl-C)
    as one line and exit 130."""
    try:
        yield
    except ValueError as err:
        fail(str(err))
    except OSError as err:
        fail(_os_message(err, out))
    except KeyboardInterrupt:
        typer.secho("aborted", fg=typer.colors.RED, err=True)
        raise typer.Exit(130) from None


def _check_new(path: str) -> None:
    """An output that must not exist yet (a bag), in a folder that can be written."""
    from egst_graph.io.outputs import check_writable

    if Path(path).exists():  # before the work: a long run must not be lost to a taken name
        fail(f"{path}: already exists; choose another path")
    with user_errors(path):
        check_writable(path)


def _check_run_dir(out: str, force: bool) -> None:
    from egst_graph.io.outputs import check_run_dir

    with user_errors(out):
        check_run_dir(out, force)


def _check_writable(out: str) -> None:
    from egst_graph.io.outputs import check_writable

    with user_errors(out):
        check_writable(out)


def _end(run: dict[str, Any], out: str, done: str) -> None:
    """Report a finished run (``done``), or an interrupted one and exit with its signal's code."""
    from egst_graph.io.outputs import INTERRUPTED
    from egst_graph.signals import exit_code

    if run["status"] != INTERRUPTED:
        typer.echo(done)
        return
    typer.secho(
        f"interrupted by {run['reason']}: {out} holds what was computed so far "
        "(run.json says interrupted)",
        fg=typer.colors.YELLOW,
        err=True,
    )
    raise typer.Exit(exit_code(run["reason"]))


@app.command(epilog=_example("egst version"))
def version() -> None:
    """Print the version (as `egst --version`)."""
    _print_version(True)


@app.command(epilog=_example("egst info out/rec"))
def info(
    path: str = typer.Argument(..., help="a recording (ROS 2 bag folder, .mcap or .db3)"),
) -> None:
    """What a recording holds: topics, counts, rates, sensor geometry, frames, LiDAR / mocap / truth."""
    from rich.console import Console

    from egst_graph.io.bag import describe

    with user_errors():
        tables, problem = describe(path)
    console = Console()
    for table in tables:
        console.print(table)
    if problem:
        fail(f"not a readable recording: {problem}")


@app.command(epilog=_example("egst plot out/rec --frame 40 --out frame40.png"))
def plot(
    path: str = typer.Argument(..., help="a recording (ROS 2 bag folder)"),
    frame: int = typer.Option(0, "--frame", help="ultrasonic frame index"),
    out: str = typer.Option(
        None, "--out", help="PNG to write", show_default="<bag>-frame<I>.png here"
    ),
) -> None:
    """A PNG of one frame in the robot frame (like the paper's Fig. 4): cones, ideal scan, LiDAR."""
    from egst_graph.io.bag import read_bag
    from egst_graph.plot import plot_frame

    target = out or f"{Path(path).name}-frame{frame:04d}.png"
    _check_writable(str(Path(target).parent))
    with user_errors(target):  # a bad bag, or a frame out of range
        rec, truth = read_bag(path)
        written = plot_frame(rec, truth, frame, target)
    typer.echo(f"wrote {written}")


@app.command(
    epilog=_example(
        "egst simulate paper-room --duration 60 --seed 5 --out out/rec",
        "egst simulate series-1 --conditions smoke,glass --schedule grouped --out out/smoky",
    )
)
def simulate(
    world: str = typer.Argument(
        ...,
        help="paper-room, series-1, series-2, l-room, corridor, doorway, cylinders, "
        "clutter, floorplan:PATH:WIDTHxHEIGHT, or a world .yaml",
    ),
    out: str = typer.Option(
        ..., "--out", help="ROS 2 bag folder to write (with its truth sidecar); must not exist"
    ),
    duration: float = typer.Option(
        None, "--duration", help="simulated seconds", show_default="from --config, else 60"
    ),
    seed: int = typer.Option(
        None, "--seed", help="random seed", show_default="from --config, else 0"
    ),
    conditions: str = typer.Option(
        None,
        "--conditions",
        help="comma-separated: smoke, dense-smoke, glass, foam, metal, heat",
        show_default="from --config, else none",
    ),
    schedule: str = typer.Option(
        None,
        "--schedule",
        help="ultrasonic firing: sequential|grouped",
        show_default="from --config, else sequential",
    ),
    config: str = typer.Option(
        None, "--config", help="SimConfig YAML, e.g. configs/sim_default.yaml"
    ),
) -> None:
    """Simulate the ultrasonic ring, LiDAR and motion capture on a random trajectory; write a bag."""
    _check_new(out)

    from egst_graph.config import SimConfig, build, load_yaml
    from egst_graph.io.bag import write_bag
    from egst_graph.sim.simulate import simulate as simulate_recording

    flags = {
        "world": world,
        "duration": duration,
        "seed": seed,
        "conditions": None
        if conditions is None
        else [c.strip() for c in conditions.split(",") if c.strip()],
    }
    with user_errors(out):  # every bad-input error of the library is a ValueError
        data = load_yaml(config) if config else {}
        data |= {key: value for key, value in flags.items() if value is not None}
        if schedule is not None:
            data["ultrasonic"] = {**data.get("ultrasonic", {}), "schedule": schedule}
        cfg = build(
            SimConfig, data, source=f"{config} + command line" if config else "command line"
        )
        rec, truth = simulate_recording(cfg, progress=True)
        written = write_bag(out, rec, truth)
    typer.echo(
        f"wrote {written}: {cfg.duration:g} s of {cfg.world} (seed {cfg.seed}), {len(truth.frame_stamps)} "
        f"frames, {len(rec.ultrasonic.stamps)} echoes, {len(rec.lidar.stamps)} scans, "
        f"{len(rec.mocap.stamps)} mocap poses"
    )


@app.command(
    epilog=_example(
        "egst train --config configs/train_default.yaml --out runs/default",
        "torchrun --nproc_per_node 2 .venv/bin/egst train --config C --out runs/x --resume",
    )
)
def train(
    config: str = typer.Option(
        ..., "--config", help="training YAML, e.g. configs/train_default.yaml"
    ),
    out: str = typer.Option(
        ..., "--out", help="run folder: checkpoints, model.safetensors + model.json"
    ),
    resume: bool = _flag(
        False, "--resume/--no-resume", "continue from the run folder's last checkpoint"
    ),
) -> None:
    """Train the learned front end on simulated data (also under torchrun with DDP)."""
    if not resume and (Path(out) / "last.safetensors").exists():
        fail(
            f"{out}: holds a training run already; pass --resume to continue it or choose another --out"
        )
    _check_writable(out)

    from frontend.train import load_config
    from frontend.train import train as run_training

    with user_errors(out):  # ConfigError, ModelFileError, data and device problems
        run_training(load_config(config), out, resume=resume)


@app.command(
    epilog=_example(
        "egst calibrate default --config configs/train_calibrated.yaml --out runs/recal/model"
    )
)
def calibrate(
    model: str = typer.Argument(..., help="model file (X, X.safetensors or X.json) or 'default'"),
    config: str = typer.Option(
        ..., "--config", help="training YAML whose validation split calibrates the model"
    ),
    out: str = typer.Option(..., "--out", help="model files to write (X: X.safetensors + X.json)"),
) -> None:
    """Calibrate a trained front end again (motion gain, covariance temperature) on the training
    config's validation worlds; the weights stay as they are."""
    _check_writable(str(Path(out).parent))

    from frontend.train import load_config, recalibrate

    with user_errors(out):
        recalibrate(model, load_config(config), out)


@app.command(epilog=_example("egst recipe configs/recipe.yaml --out runs/recipe"))
def recipe(
    config: str = typer.Argument(..., help="recipe YAML, e.g. configs/recipe.yaml"),
    out: str = typer.Option(
        ..., "--out", help="run folder: a folder per stage, its configs, times.json, the cache"
    ),
) -> None:
    """Train the front end's whole recipe, stage after stage; run it again to continue one that
    stopped (finished stages are kept)."""
    _check_writable(out)

    from frontend.recipe import StageFailed, load_recipe, run_recipe

    with user_errors(out):
        try:
            run_recipe(load_recipe(config), out)
        except StageFailed as err:
            fail(str(err))


@app.command(epilog=_example("egst frontend out/rec --out out/paper"))
def frontend(
    rec: str = typer.Argument(..., help="a recording (ROS 2 bag folder, .mcap or .db3)"),
    out: str = typer.Option(
        ..., "--out", help="output folder: trajectory.tum, egst/ bag, run.json"
    ),
    model: str = typer.Option(
        None, "--model", help="model file", show_default="the shipped egst_graph/models/default"
    ),
    force: bool = _force(),
) -> None:
    """Run the learned front end alone (the paper's pipeline): generated scans and composed odometry."""
    _check_run_dir(out, force)

    from egst_graph.io.bag import read_bag
    from egst_graph.io.outputs import clear_run_dir
    from egst_graph.signals import stop_on_signals
    from frontend.inference import FrontEnd
    from frontend.run import run_frontend

    with user_errors(out):  # BagError, GeometryMismatch, ModelFileError, a full disk
        recording, _ = read_bag(rec)
        front = FrontEnd.load(model)
        front.check_geometry(recording.ring, rec)
        clear_run_dir(out)
        with stop_on_signals() as stop:
            run = run_frontend(recording, out, front, stop)
    t = run["timings"].get("frontend", {"median_ms": float("nan")})
    _end(
        run,
        out,
        f"wrote {out}: {run['frames']} frames, front end {t['median_ms']:.1f} ms per frame (median)",
    )


@app.command(
    epilog=_example(
        "egst emulate series-1 --link /tmp/a21 --protocol a21-modbus",
        "egst emulate paper-room --link /tmp/us --dead 3 --drop-at 20 --garbage 0.05",
        "egst emulate paper-room --link /tmp/us --odometry-to udp://127.0.0.1:5600",
    )
)
def emulate(
    world: str = typer.Argument(
        ..., help="world name (paper-room, corridor, ...) or floorplan:PATH:WxH"
    ),
    link: list[str] = typer.Option(
        ...,
        "--link",
        help="where to symlink the port; UART: one PATH gives PATH01..PATH12, or repeat per sensor",
    ),
    protocol: str = typer.Option(
        None, help="a21-uart | a21-modbus", show_default="from --config, else a21-uart"
    ),
    seed: int = typer.Option(0, help="world and trajectory seed"),
    duration: float = typer.Option(600.0, help="seconds of simulated driving (then it stops)"),
    truth: str = typer.Option(
        None, help="write the robot's true trajectory here (TUM, wall-clock stamps)"
    ),
    config: str = typer.Option(
        None, help="YAML with `emulator:`, `ultrasonic:`, `wheel_odometry:` and `imu:` sections"
    ),
    odometry_to: str = typer.Option(
        None,
        "--odometry-to",
        help="also send the robot base's wheel odometry and gyro lines to this udp://HOST:PORT "
        "(README 'Odometry input without ROS')",
        show_default="not sent",
    ),
    garbage: float = typer.Option(
        None, help="chance of random bytes before an answer", show_default="from --config, else 0"
    ),
    corrupt: float = typer.Option(
        None, help="chance of a wrong checksum / CRC", show_default="from --config, else 0"
    ),
    dead: list[int] = typer.Option(
        [], "--dead", help="sensor number (1-based) that never answers; repeatable"
    ),
    drop_at: float = typer.Option(
        None, help="unplug every port this many seconds in", show_default="never"
    ),
    drop_for: float = typer.Option(2.0, help="... for this many seconds"),
    delay_scale: float = typer.Option(
        None, help="scale the A21's 15-140 ms answer delays", show_default="from --config, else 1"
    ),
) -> None:
    """A virtual DYP-A21 array on pseudo-terminals, answering from a simulated robot in real time."""
    from contextlib import nullcontext

    from egst_graph.config import ImuConfig, UltrasonicConfig, WheelOdometryConfig, build, load_yaml
    from egst_graph.hardware.driver import port_links
    from egst_graph.hardware.emulator import (
        EmulatorConfig,
        OdometrySender,
        SimulatedRobot,
        VirtualArray,
        serve,
    )
    from egst_graph.io.outputs import write_tum
    from egst_graph.signals import stop_on_signals

    with user_errors():  # ConfigError, unknown world, a link that cannot be made
        data, src = (load_yaml(config), config) if config else ({}, "options")
        overrides = {
            k: v
            for k, v in dict(
                protocol=protocol,
                garbage_prob=garbage,
                corrupt_prob=corrupt,
                delay_scale=delay_scale,
                dead_sensors=tuple(dead) or None,
            ).items()
            if v is not None
        }
        emu = build(EmulatorConfig, {**data.get("emulator", {}), **overrides}, f"{src}[emulator]")
        sensors = build(UltrasonicConfig, data.get("ultrasonic", {}), f"{src}[ultrasonic]")
        robot = SimulatedRobot.create(world, seed, duration, sensors)
        links = port_links(link, emu.protocol, robot.n_sensors)
        array = VirtualArray(robot, links, emu, seed=seed)
        sender = None
        if odometry_to is not None:
            wheel = build(
                WheelOdometryConfig, data.get("wheel_odometry", {}), f"{src}[wheel_odometry]"
            )
            imu = build(ImuConfig, data.get("imu", {}), f"{src}[imu]")
            sender = OdometrySender(robot, odometry_to, wheel, imu, seed)
    if truth:
        with user_errors(truth):
            write_tum(truth, *robot.truth())
    typer.echo(
        f"virtual {emu.protocol} array, {robot.n_sensors} sensors, world {world} (seed {seed}):"
    )
    for p in array.links:
        typer.echo(f"  {p}")
    if sender is not None:
        typer.echo(
            f"  odometry {1 / sender.periods['odom']:g} Hz, gyro {1 / sender.periods['gyro']:g} Hz "
            f"-> {odometry_to}"
        )
    with stop_on_signals() as stop, sender or nullcontext():
        serve(array, duration, (drop_at, drop_for) if drop_at is not None else None, stop)


@app.command(
    epilog=_example(
        "egst emulate series-1 --link /tmp/us  (another shell: the virtual array, 12 UART ports)",
        "egst live --port /tmp/us --protocol a21-uart --schedule grouped --out out/live",
        "egst live --port /tmp/us --schedule grouped --odometry-input udp://127.0.0.1:5600 "
        "--out out/live-odom  (with egst emulate ... --odometry-to udp://127.0.0.1:5600)",
        "egst live --replay out/rec --rate 2 --out out/replay",
    )
)
def live(
    out: str = typer.Option(
        ..., help="output folder, refreshed while running (trajectory.tum, map.pgm/yaml, run.json)"
    ),
    port: list[str] = typer.Option(
        [],
        "--port",
        help="serial port or pyserial URL; UART: repeat in sensor order "
        "(one PATH stands for PATH01..PATH12)",
        show_default=False,
    ),
    protocol: str = typer.Option(
        None, help="a21-uart | a21-modbus", show_default="from --config, else a21-uart"
    ),
    replay: str = typer.Option(None, help="replay this SPEC bag instead of reading sensors"),
    rate: float = typer.Option(1.0, help="replay speed (1 = real time, 0 = as fast as possible)"),
    schedule: str = typer.Option(
        None,
        help="sequential | grouped (only grouped reaches 3 Hz with UART)",
        show_default="from --config, else sequential",
    ),
    config: str = typer.Option(
        None, help="YAML with `driver:` (ports, addresses, timeouts...) and `live:` sections"
    ),
    map_config: str = typer.Option(
        None, help="back-end YAML, as for `egst map --config` (configs/map_default.yaml)"
    ),
    backend: str = typer.Option(
        None,
        help="none (the paper's plain composition) | graph",
        show_default="from --map-config, else graph",
    ),
    model: str = typer.Option(None, help="front-end model", show_default="the shipped one"),
    odometry: str = _odometry_option(),
    odometry_input: str = typer.Option(
        None,
        "--odometry-input",
        help="live sensors: listen for the base's wheel odometry and gyro lines on udp://HOST:PORT "
        "(README 'Odometry input without ROS'); --odometry then defaults to learned,wheel,imu",
        show_default="from --config (live: odometry_input: url:), else none",
    ),
    record: str = typer.Option(
        None, help="also record the echoes as a SPEC bag here (must not exist)"
    ),
    duration: float = typer.Option(
        None, help="stop after this many seconds", show_default="until Ctrl-C"
    ),
    force: bool = _force(),
) -> None:
    """Live SLAM from an A21 array (or a bag replayed in real time); Ctrl-C finishes cleanly."""
    if (replay is None) == (not port):
        fail("give either --port (live sensors) or --replay REC")
    if rate < 0:
        fail(f"--rate {rate}: must be >= 0 (0 = as fast as possible)")
    if replay is not None and odometry_input is not None:
        fail("--odometry-input is for live sensors: a replay takes /odom and /imu from its bag")
    _check_run_dir(out, force)
    if record:
        _check_new(record)

    from contextlib import nullcontext

    from egst_graph.hardware.driver import A21Driver, steady_clock
    from egst_graph.hardware.odometry_input import OdometryReceiver
    from egst_graph.io.outputs import clear_run_dir
    from egst_graph.live import InThread, LiveSession, live_configs, replay_frames, run
    from egst_graph.signals import stop_on_signals

    clock = steady_clock()  # the frames' and the odometry's one time line
    with user_errors(out):  # ConfigError, no such port: before the heavy imports
        drv_cfg, live_cfg = live_configs(config, port, protocol, schedule, odometry_input)
        driver = A21Driver(drv_cfg, clock) if replay is None else None
    rec, front, mapper, meta = _live_parts(
        out, replay, drv_cfg, live_cfg, map_config, backend, model, odometry
    )
    receiver = None
    if driver is not None and live_cfg.odometry_input.url is not None:
        with user_errors(out):  # the port taken
            receiver = OdometryReceiver(live_cfg.odometry_input, mapper.wheel, mapper.gyro, clock)
    with stop_on_signals() as stop, user_errors(out), receiver or nullcontext():
        clear_run_dir(out)
        if driver is None:
            frames, errors = replay_frames(rec, rate, stop.is_set), None
        else:
            frames = InThread(
                driver.frames(stop.is_set), stop, live_cfg.max_backlog, live_cfg.status_s
            )

            def errors() -> dict:
                return {**driver.stats.summary(), "dropped_frames": frames.dropped}

        session = LiveSession(front, mapper, out, live_cfg, record, errors, meta, receiver)
        try:
            summary = run(session, frames, stop, duration)
        finally:
            if driver is not None:
                driver.close()
    lat = summary["latency_ms"]
    typer.echo(
        f"{summary['frames']} frames -> {out} ({summary['status']})"
        + (f"; latency median {lat['median']:.1f} ms, p95 {lat['p95']:.1f} ms" if lat else "")
    )


def _live_parts(out, replay, drv_cfg, live_cfg, map_config, backend, model, odometry) -> tuple:
    """A live run's replayed recording (None: sensors), front end, mapper and run.json meta,
    checked against each other (the ring) before anything runs."""
    import torch

    from egst_graph.frames import RingGeometry
    from egst_graph.io.bag import read_bag
    from egst_graph.live import live_mapper_config
    from egst_graph.pipeline import build_mapper, mapper_config, model_info
    from frontend.inference import FrontEnd

    torch.set_num_threads(1)  # one core for the maths; the driver's thread must never wait
    with user_errors(out):  # ConfigError, BagError, GeometryMismatch, ModelFileError
        map_cfg = live_mapper_config(
            mapper_config(map_config, backend, odometry=odometry), live_cfg
        )
        rec = read_bag(replay)[0] if replay else None
        if rec is not None and len(rec.frames()) < 2:
            fail(f"{replay}: {len(rec.frames())} ultrasonic frame(s); nothing to replay")
        front = FrontEnd.load(model)
        ring = rec.ring if rec is not None else RingGeometry.from_config(drv_cfg.ring)
        front.check_geometry(ring, replay or "the driver config")
    meta = {
        "source": replay or list(drv_cfg.ports),
        "protocol": None if rec else drv_cfg.protocol,
        "input_events": list(rec.events) if rec is not None else [],
        "model": model_info(front.name),
        "config": {
            "driver": drv_cfg.model_dump(mode="json"),
            "live": live_cfg.model_dump(mode="json"),
            "mapper": map_cfg.model_dump(mode="json"),
        },
    }
    if rec is not None:
        mapper, odometry_events = build_mapper(rec, map_cfg)
        meta["input_events"] += odometry_events
    else:
        mapper = _sensor_mapper(ring, map_cfg, live_cfg.odometry_input, meta["input_events"])
    return rec, front, mapper, meta


def _sensor_mapper(ring, map_cfg, odometry_input, events: list[str]):
    """Live sensors' back end: the learned front end plus the wheel odometry and gyro the
    odometry input brings (``odometry.sources``: those asked for; wheel or imu without an input
    is an error naming it), buffers that the receiver fills."""
    from backend.mapper import Mapper
    from backend.motion import Gyro, WheelOdometry
    from egst_graph.pipeline import odometry_sources

    url = odometry_input.url
    asked = map_cfg.odometry.sources or ()
    classical = [s for s in asked if s != "learned"]
    if classical and url is None:
        fail(
            f"odometry sources {','.join(asked)} (--odometry or the back-end config): "
            f"{' and '.join(classical)} need the robot base's odometry input; give "
            "--odometry-input udp://HOST:PORT (or live: odometry_input: url: in --config)"
        )
    used, more = odometry_sources(map_cfg, wheel=url is not None, imu=url is not None)
    events += more
    wheel = WheelOdometry(map_cfg.wheel) if "wheel" in used else None
    gyro = Gyro(map_cfg.gyro) if "imu" in used else None
    learned = "learned" in used
    return Mapper(ring, map_cfg, wheel, gyro, learned)


@app.command(
    "map",
    epilog=_example(
        "egst map out/rec --out out/map",
        "egst map out/rec --out out/map --force --no-loops --echo",
        "egst map out/rec --out out/map-wheel --odometry wheel,imu",
    ),
)
def map_command(
    rec: str = typer.Argument(..., help="a recording (ROS 2 bag folder, .mcap or .db3)"),
    out: str = typer.Option(
        ..., "--out", help="output folder: trajectory.tum, map.pgm/yaml/png, egst/, run.json"
    ),
    config: str = typer.Option(
        None,
        "--config",
        help="back-end YAML",
        show_default="the built-in defaults, as configs/map_default.yaml",
    ),
    backend: str = typer.Option(
        None,
        "--backend",
        help="none (the paper's plain composition) or graph",
        show_default="from --config, else graph",
    ),
    model: str = typer.Option(
        None, "--model", help="front-end model file", show_default="the shipped one"
    ),
    scan_to_map: bool = _flag(
        None, "--scan-to-map/--no-scan-to-map", "scan-to-map factors", "from --config, else on"
    ),
    echo: bool = _flag(None, "--echo/--no-echo", "raw-echo factors", "from --config, else off"),
    anchor: bool = _flag(
        None, "--anchor/--no-anchor", "map-anchored pose factors", "from --config, else off"
    ),
    loops: bool = _flag(None, "--loops/--no-loops", "loop closure", "from --config, else on"),
    fixed_cov: bool = _flag(
        False, "--fixed-cov/--learned-cov", "fixed odometry covariance instead of the learned one"
    ),
    odometry: str = _odometry_option(),
    force: bool = _force(),
) -> None:
    """Map a recording offline: learned front end, pose graph (batch at the end), occupancy map."""
    _check_run_dir(out, force)

    import torch

    from egst_graph.io.bag import read_bag
    from egst_graph.io.outputs import clear_run_dir
    from egst_graph.pipeline import RunInfo, mapper_config, model_info, run_map
    from egst_graph.signals import stop_on_signals
    from frontend.inference import FrontEnd

    torch.set_num_threads(1)  # SPEC: compute time per frame on one CPU core
    with user_errors(out):  # ConfigError, BagError, GeometryMismatch, ModelFileError, full disk
        cfg = mapper_config(
            config, backend, scan_to_map, echo, loops, fixed_cov, odometry, anchor=anchor
        )
        recording, truth = read_bag(rec)
        front = FrontEnd.load(model)
        front.check_geometry(recording.ring, rec)
        clear_run_dir(out)
        info = RunInfo(rec, model=model_info(front.name))
        with stop_on_signals() as stop:
            run = run_map(recording, out, front, cfg, truth=truth, info=info, stop=stop)
    t = run["timings"].get("total", {"median_ms": float("nan")})
    metrics = " (metrics.json)" if "metrics.json" in run["outputs"] else ""
    _end(
        run,
        out,
        f"wrote {out}{metrics}: {run['frames']} frames, {t['median_ms']:.1f} ms per frame "
        f"(median), {len(run['events'])} event(s) in run.json",
    )


@app.command(epilog=_example("egst ablate --config configs/ablation.yaml --out runs/ablation"))
def ablate(
    config: str = typer.Option(..., "--config", help="ablation YAML, e.g. configs/ablation.yaml"),
    out: str = typer.Option(
        ..., "--out", help="folder: ablation.md, ablation.csv, per_recording.json, figures/, runs/"
    ),
) -> None:
    """The ablation / comparison table: every method on the same held-out simulated recordings."""
    if (Path(out) / "per_recording.json").exists():  # before running: keep a finished table
        fail(f"{out}: holds an ablation already; choose another --out")
    _check_writable(out)

    from eval.ablation import load_config, run_ablation
    from eval.ablation_table import print_table

    with user_errors(out):  # ConfigError, AblationError, ModelFileError, no such file
        cfg = load_config(config)
        rows, _ = run_ablation(cfg, out, config, progress=True)
    print_table(rows, f"Ablation: {len(cfg.recordings)} held-out recording(s)")
    typer.echo(f"wrote {out}/ablation.md, ablation.csv, per_recording.json, figures/ and runs/")


@app.command(epilog=_example("egst demo --out out/demo"))
def demo(
    out: str = typer.Option("out/demo", "--out", help="folder for the table, figures and runs"),
    config: str = typer.Option(
        None, "--config", help="demo YAML", show_default="configs/demo.yaml"
    ),
) -> None:
    """The paper's comparison in a few minutes: its room (series I and II), the full system with the
    shipped model against the LiDAR baseline; table and figures into --out."""
    _check_writable(out)

    from eval.ablation_table import print_table
    from eval.demo import run_demo

    with user_errors(out):  # DemoError (no shipped model), ConfigError, ModelFileError
        rows, wall, cpu = run_demo(out, config)
    print_table(rows, "EGST-Graph demo: the paper's room, series I and II")
    typer.echo(
        f"wrote {out}/ablation.md, ablation.csv, figures/ in {wall / 60:.1f} min ({cpu / 60:.1f} min of CPU)"
    )


@app.command("eval", epilog=_example("egst eval out/map --truth out/rec"))
def eval_command(
    run_dir: str = typer.Argument(
        ..., help="a run folder (trajectory.tum; map.yaml and egst/ when present)"
    ),
    truth: str = typer.Option(
        ..., "--truth", help="the recording it came from (truth sidecar, else /mocap/pose)"
    ),
    figures: bool = _flag(True, "--figures/--no-figures", "trajectory, error and map figures"),
) -> None:
    """Score a run against ground truth (SPEC section 4): metrics.json and figures in the run folder."""
    _check_writable(run_dir)

    from egst_graph.io.bag import read_bag
    from eval.report import evaluate_run

    with user_errors(run_dir):  # BagError, no trajectory.tum, no ground truth, bad map
        rec, sidecar = read_bag(truth)
        m = evaluate_run(run_dir, sidecar, rec.mocap, figures=figures)
    t = m["trajectory"]
    line = f"ATE {t['ate_m']:.3f} m ({t['ate_percent']:.2f} %), RPE {t['rpe_trans_percent']:.2f} % {t['rpe_rot_deg_per_m']:.3f} deg/m"
    if "map" in m:
        line += f", map F1 {m['map']['f1']:.3f} IoU {m['map']['iou']:.3f}"
    typer.echo(f"wrote {run_dir}/metrics.json: {line}")


def _lidar_input(rec: str | None, carmen: str | None, every: int) -> tuple:
    """(stamps, ranges, angles, mount, truth, mocap, odometry) of a bag's /scan or a CARMEN log;
    odometry: the robot's at the scans (the log's ODOM lines, the bag's /odom), None without."""
    from egst_graph.io.bag import read_bag
    from eval.baselines.lidar import odometry_at
    from eval.data.carmen import read_carmen

    if carmen:
        log = read_carmen(carmen).subsample(every)
        odometry = None if log.odometry is None else log.odometry.at_scans()
        return log.stamps, log.ranges, log.angles, None, None, log.truth(), odometry
    recording, truth = read_bag(rec)
    scans = recording.lidar
    if scans is None or len(scans.stamps) < 3:
        raise ValueError(f"{rec}: no /scan messages to run the LiDAR baseline on")
    stamps = scans.stamps[::every]
    odom = recording.odom
    return (
        stamps,
        scans.ranges[::every],
        scans.angles,
        recording.lidar_mount,
        truth,
        recording.mocap,
        None if odom is None else odometry_at(odom, stamps),
    )


@app.command(
    epilog=_example(
        "egst lidar out/rec --out out/lidar",
        "egst lidar --carmen ../shared/data/carmen/intel-corrected.log.gz --every 2 --out out/intel",
    )
)
def lidar(
    rec: str = typer.Argument(None, help="a recording with /scan (ROS 2 bag folder)"),
    carmen: str = typer.Option(None, "--carmen", help="instead: a CARMEN log (*.log or *.log.gz)"),
    out: str = typer.Option(
        ..., "--out", help="output folder: trajectory.tum, map.pgm/yaml/png, run.json, metrics.json"
    ),
    every: int = typer.Option(1, "--every", min=1, help="use every N-th scan"),
    config: str = typer.Option(None, "--config", help="YAML with a `lidar_baseline:` section"),
    odometry: str = typer.Option(
        None,
        "--odometry",
        help="auto: the robot's odometry (/odom, the log's ODOM lines) as the motion prior where "
        "the input has it; none: scans only",
        show_default="from --config, else auto",
    ),
    force: bool = _force(),
) -> None:
    """The Cartographer-style LiDAR baseline (kiss-icp, submaps, loop closure, GTSAM) on /scan or a CARMEN log."""
    if (rec is None) == (carmen is None):
        fail("give either a recording REC or --carmen LOG")
    _check_run_dir(out, force)

    from rich.progress import Progress

    from egst_graph.config import build, load_yaml
    from egst_graph.io.outputs import FINISHED, clear_run_dir
    from egst_graph.signals import stop_on_signals
    from eval.baselines.lidar import BaselineConfig, run_into
    from eval.report import evaluate_run

    with user_errors(out):  # ConfigError, CarmenError, BagError, a full disk
        data = load_yaml(config).get("lidar_baseline", {}) if config else {}
        data |= {} if odometry is None else {"odometry": odometry}
        source = f"{config}[lidar_baseline] + command line" if config else "command line"
        cfg = build(BaselineConfig, data, source)
        stamps, ranges, angles, mount, truth, mocap, odom = _lidar_input(rec, carmen, every)
        clear_run_dir(out)
        used = cfg.odometry == "auto" and odom is not None
        extra = {
            "source": carmen or rec,
            "every": every,
            "odometry": "used" if used else ("none" if cfg.odometry == "none" else "absent"),
            "config": cfg.model_dump(mode="json"),
        }
        with Progress(transient=True) as bar, stop_on_signals() as stop:
            task = bar.add_task("LiDAR baseline", total=len(stamps))
            result, run = run_into(
                out,
                stamps,
                ranges,
                angles,
                cfg,
                mount,
                extra,
                lambda k, n: bar.update(task, completed=k),
                stop,
                odom,
            )
        scored = run["status"] == FINISHED and (truth is not None or mocap is not None)
        m = evaluate_run(out, truth, mocap) if scored else None
    s = result.summary()
    score = f"; ATE {m['trajectory']['ate_m']:.3f} m (metrics.json)" if m else ""
    _end(
        run,
        out,
        f"wrote {out}: {s['scans']} scans, {s['loops']} loop closures, odometry "
        f"{extra['odometry']}, {s['ms_median']:.0f} ms per scan (median){score}",
    )


@app.command(
    "carmen-to-bag",
    epilog=_example(
        "egst carmen-to-bag ../shared/data/carmen/intel-corrected.log.gz --duration 90 --out out/intel"
    ),
)
def carmen_to_bag(
    log: str = typer.Argument(
        ...,
        help="a CARMEN log (*.log or *.log.gz), e.g. ../shared/data/carmen/intel-corrected.log.gz",
    ),
    out: str = typer.Option(
        ..., "--out", help="ROS 2 bag folder to write (with its truth sidecar); must not exist"
    ),
    duration: float = typer.Option(
        None, "--duration", help="simulate only the first seconds of the log", show_default="all"
    ),
    seed: int = typer.Option(
        None,
        "--seed",
        help="random seed of the sensor models",
        show_default="from --config, else 0",
    ),
    config: str = typer.Option(
        None, "--config", help="YAML with a `real_geometry:` section (sim: sensor models)"
    ),
    odometry: str = typer.Option(
        None,
        "--odometry",
        help="/odom from the log's ODOM lines (log), from the wheel odometry model (simulated), "
        "or the log's where it has them (auto)",
        show_default="from --config, else auto",
    ),
) -> None:
    """Real-geometry recording: the log's building map, real trajectory and real odometry, our simulated sensors along it."""
    _check_new(out)

    from rich.progress import Progress

    from egst_graph.config import build, load_yaml
    from egst_graph.io.bag import write_bag
    from eval.data.carmen import read_carmen
    from eval.data.real_geometry import RealGeometryConfig, carmen_recording

    with user_errors(out):  # ConfigError, CarmenError, BagError
        data = load_yaml(config).get("real_geometry", {}) if config else {}
        given = {"max_duration": duration, "seed": seed, "odometry": odometry}
        data |= {k: v for k, v in given.items() if v is not None}
        cfg = build(
            RealGeometryConfig,
            data,
            f"{config}[real_geometry] + command line" if config else "command line",
        )
        carmen_log = read_carmen(log)
        with Progress(transient=True) as bar:
            tasks: dict[str, int] = {}

            def show(stage: str, done: float, total: float) -> None:
                if stage not in tasks:
                    tasks[stage] = bar.add_task(stage, total=total)
                bar.update(tasks[stage], completed=done)

            rec, truth = carmen_recording(carmen_log, cfg, show)
        written = write_bag(out, rec, truth)
    typer.echo(
        f"wrote {written}: {truth.frame_stamps[-1]:.0f} s of {truth.meta['world']}, {len(truth.segments)} wall "
        f"segments, {len(truth.frame_stamps)} frames, {len(rec.ultrasonic.stamps)} echoes, "
        f"{len(rec.lidar.stamps)} scans, {truth.meta['odometry']} odometry"
    )
