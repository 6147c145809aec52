"""The ``egst`` command line: a thin typer layer over the library (imports stay inside commands)."""

from __future__ import annotations

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, help="EGST-Graph: ultrasonic SLAM.")


@app.callback()
def main() -> None:
    """EGST-Graph: ultrasonic SLAM (simulate, train, map, evaluate, live)."""


def fail(message: str) -> None:
    """Print a clear error for the user and exit 2: no traceback for bad input."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


@app.command()
def version() -> None:
    """Print the version."""
    from egst_graph import __version__

    typer.echo(__version__)


@app.command()
def info(path: str = typer.Argument(..., help="a recording (ROS 2 bag folder, .mcap or .db3)")) -> None:
    """What a recording holds: topics, counts, rates, sensor geometry, frames, LiDAR / mocap / truth."""
    from rich.console import Console

    from egst_graph.bag import BagError, describe

    try:
        tables, problem = describe(path)
    except BagError as err:
        fail(str(err))
    console = Console()
    for table in tables:
        console.print(table)
    if problem:
        fail(f"not a readable recording: {problem}")


@app.command()
def plot(path: str = typer.Argument(..., help="a recording (ROS 2 bag folder)"),
         frame: int = typer.Option(0, "--frame", help="ultrasonic frame index"),
         out: str = typer.Option(None, "--out", help="PNG to write (default: <bag>-frame<I>.png here)")) -> None:
    """A PNG of one frame in the robot frame (like the paper's Fig. 4): cones, ideal scan, LiDAR."""
    from pathlib import Path

    from egst_graph.bag import read_bag
    from egst_graph.plot import plot_frame

    try:
        rec, truth = read_bag(path)
        written = plot_frame(rec, truth, frame, out or f"{Path(path).name}-frame{frame:04d}.png")
    except ValueError as err:  # BagError included: a bad bag, or a frame out of range
        fail(str(err))
    typer.echo(f"wrote {written}")


@app.command()
def simulate(
    world: str = typer.Argument(..., help="paper-room, series-1, series-2, l-room, corridor, doorway, cylinders, "
                                          "clutter, floorplan:PATH:WIDTHxHEIGHT, or a world .yaml"),
    out: str = typer.Option(..., "--out", help="ROS 2 bag folder to write (with its truth sidecar)"),
    duration: float = typer.Option(None, "--duration", help="simulated seconds (default: from --config, else 60)"),
    seed: int = typer.Option(None, "--seed", help="random seed (default: from --config, else 0)"),
    conditions: str = typer.Option(None, "--conditions", help="comma-separated: smoke,glass,foam,metal"),
    schedule: str = typer.Option(None, "--schedule", help="ultrasonic firing: sequential|grouped"),
    config: str = typer.Option(None, "--config", help="SimConfig YAML, e.g. configs/sim_default.yaml"),
) -> None:
    """Simulate the ultrasonic ring, LiDAR and motion capture on a random trajectory; write a bag."""
    from pathlib import Path

    from egst_graph.bag import write_bag
    from egst_graph.config import SimConfig, build, load_yaml
    from egst_graph.simulate import simulate as simulate_recording

    if Path(out).exists():  # before simulating: a long run must not be lost to a taken name
        fail(f"{out}: already exists; choose another --out")
    flags = {"world": world, "duration": duration, "seed": seed,
             "conditions": None if conditions is None else [c.strip() for c in conditions.split(",") if c.strip()]}
    try:  # every bad-input error of the library (config, world, trajectory, bag) is a ValueError
        data = load_yaml(config) if config else {}
        data |= {key: value for key, value in flags.items() if value is not None}
        if schedule is not None:
            data["ultrasonic"] = {**data.get("ultrasonic", {}), "schedule": schedule}
        cfg = build(SimConfig, data, source=f"{config} + command line" if config else "command line")
        rec, truth = simulate_recording(cfg, progress=True)
        written = write_bag(out, rec, truth)
    except ValueError as err:
        fail(str(err))
    typer.echo(f"wrote {written}: {cfg.duration:g} s of {cfg.world} (seed {cfg.seed}), {len(truth.frame_stamps)} "
               f"frames, {len(rec.ultrasonic.stamps)} echoes, {len(rec.lidar.stamps)} scans, "
               f"{len(rec.mocap.stamps)} mocap poses")


@app.command()
def train(
    config: str = typer.Option(..., "--config", help="training YAML, e.g. configs/train_default.yaml"),
    out: str = typer.Option(..., "--out", help="run folder: checkpoints, model.safetensors + model.json"),
    resume: bool = typer.Option(False, "--resume", help="continue from the run folder's last checkpoint"),
) -> None:
    """Train the learned front end on simulated data (also under torchrun with DDP)."""
    from pathlib import Path

    from frontend.train import load_config, train as run_training

    if not resume and (Path(out) / "last.safetensors").exists():
        fail(f"{out}: holds a training run already; pass --resume to continue it or choose another --out")
    try:
        run_training(load_config(config), out, resume=resume)
    except ValueError as err:  # ConfigError, ModelFileError, data and device problems
        fail(str(err))


@app.command()
def frontend(
    rec: str = typer.Argument(..., help="a recording (ROS 2 bag folder, .mcap or .db3)"),
    out: str = typer.Option(..., "--out", help="output folder: trajectory.tum, egst/ bag, run.json"),
    model: str = typer.Option(None, "--model", help="model file [default: the shipped egst_graph/models/default]"),
) -> None:
    """Run the learned front end alone (the paper's pipeline): generated scans and composed odometry."""
    from egst_graph.bag import read_bag
    from frontend.run import run_frontend

    try:
        recording, _ = read_bag(rec)
        run = run_frontend(recording, out, model)
    except ValueError as err:  # BagError, GeometryMismatch, ModelFileError
        fail(str(err))
    t = run["timings"]["frontend"]
    typer.echo(f"wrote {out}: {run['frames']} frames, front end {t['median_ms']:.1f} ms per frame (median)")
