"""`refpath simulate`: a simulated recording (built-in campus or a world on any reference map)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ._common import err_console, fail, print_json, progress_bar, user_errors


def register(app: typer.Typer) -> None:
    @app.command()
    def simulate(
        world: Annotated[str | None, typer.Argument(help="Built-in world: campus or campus-mini (or use --map).")] = None,
        out: Annotated[Path | None, typer.Option("--out", help="Dataset folder to write (its name becomes the dataset name); default: the store, named after the world.")] = None,
        map_file: Annotated[Path | None, typer.Option("--map", help="Build the world on this reference map (osm, geojson, dxf, segments).")] = None,
        path_file: Annotated[Path | None, typer.Option("--path", help="With --map: drive along this trajectory's x, y (tum, kitti, csv, ...).")] = None,
        seed: Annotated[int, typer.Option("--seed", help="Seed of all sensor noise (and of a --map world's clutter).")] = 0,
        scans: Annotated[int | None, typer.Option("--scans", help="Number of scans (default: the world's full run).")] = None,
        vibration: Annotated[float, typer.Option("--vibration", help="Body roll/pitch vibration on rough pavement, deg RMS per axis at 1-6 Hz, which the 10 Hz odometry barely follows (0 = a smooth ride).")] = 0.0,
        map_noise: Annotated[float, typer.Option("--map-noise", help="Survey error of the reference map: every corner displaced by at most this, m (the paper's ALK: 0.04; 0 = the exact outlines). Stored as the manifest's map_accuracy_m.")] = 0.04,
        profile: Annotated[str, typer.Option("--profile", help="realistic: the real robot's error sources (range physics, scanner miscalibration, timing, slip and jolts, non-ideal surfaces, moving people and cars); the recorder is the paper's synchronised ScanDrive; realistic-host-stamped: the same with a generic host-stamped recorder (latency, jitter, the line sweep left in the points); ideal: none of them (the earlier simulator's data, byte for byte).")] = "realistic",
        without: Annotated[str | None, typer.Option("--without", help="Switch sources of the realistic profile off, comma-separated: range, calibration, timing, motion, surfaces, dynamics.")] = None,
        overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing dataset folder.")] = False,
        json_out: Annotated[bool, typer.Option("--json", help="Print a JSON summary on stdout.")] = False,
        quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
    ) -> None:
        """Simulate the robot driving through a world; write the dataset (with truth) to --out."""
        from ..hardware import simulate as sim
        from ..store import Store

        if (world is None) == (map_file is None):
            fail("give exactly one of a built-in world (campus, campus-mini) or --map FILE")
        if out is None:  # into the default store (REFPATH_DATA_DIR), named after the world
            from ..store import open_store

            store, name = open_store(), world or Path(map_file).stem
        else:
            out = Path(out)
            store, name = Store(out.parent if str(out.parent) else "."), out.name
        if path_file is not None and map_file is None:
            fail("--path needs --map (the built-in worlds have their own path)")
        if not (vibration >= 0 and vibration < 90):  # also rejects nan
            fail(f"--vibration: {vibration} must be a number of degrees in [0, 90)")
        with user_errors():
            if not (map_noise >= 0 and map_noise <= 1.0):  # also rejects nan
                fail(f"--map-noise: {map_noise} must be metres in [0, 1]")
            from ..hardware.realism import profile as realism_profile

            config = sim.SimulationConfig(vibration=sim.VibrationConfig(rms_deg=vibration), map_noise=map_noise,
                                          realism=realism_profile(profile, without or ()))
            if map_file is not None:
                from ..formats.maps import read_map
                from ..hardware.mapworld import DEFAULT_MAP_SCANS, map_scenario

                waypoints = None
                if path_file is not None:
                    from ..formats.trajectories import read_trajectory

                    waypoints = read_trajectory(path_file).poses[:, :2]
                scenario = map_scenario(read_map(map_file), seed=seed, n_scans=scans, path_waypoints=waypoints,
                                        name=name, source=str(map_file))
                target, total = scenario, scans or min(DEFAULT_MAP_SCANS, scenario.n_scans)
            else:
                if world not in sim.BUILTIN:
                    fail(f"unknown world {world!r}: choose one of {', '.join(sim.BUILTIN)} or use --map FILE")
                target, total = world, scans or (sim.campus_mod.CAMPUS_SCANS if world == "campus" else sim.campus_mod.MINI_SCANS)
            if store.exists(name) and not overwrite:
                fail(f"{store.path(name)}: dataset already exists (use --overwrite)")
            with progress_bar(f"simulating {name}", total, enabled=not quiet) as advance:
                ds = sim.simulate(target, seed=seed, n_scans=total, progress=lambda done, n: advance(), name=name,
                                  config=config)
            written = store.write_dataset(ds, overwrite=overwrite)
        counts = ds.scans.offsets[1:] - ds.scans.offsets[:-1]
        summary = {"path": str(written), "name": ds.manifest.name, "n_scans": ds.manifest.n_scans,
                   "points_per_scan": ds.manifest.extra["points_per_scan"],
                   "valid_points_mean": float(counts.mean()), "seed": seed, "vibration_deg": vibration, "map_noise_m": map_noise,
                   "profile": ds.manifest.extra["realism"]["profile"],
                   "path_length_m": ds.manifest.extra["path_length_m"],
                   "n_buildings": ds.map.n_buildings, "n_segments": len(ds.map.segments)}
        if json_out:
            print_json(summary)
        else:
            err_console.print(f"wrote {summary['n_scans']} scans ({summary['path_length_m']:.0f} m) to {written}")
