"""Regional screening benchmark: the whole pipeline, lines per second per core, figures off and on.

Two regions:

* the synthetic one (default, built in a temporary folder): a 2 km x 1.5 km
  DEM (10 m cells) of a valley flank - a 42 deg slope below the crest, a
  68 deg cliff, a 33 deg talus apron, a 3 deg valley floor - with smoothed
  noise; ten source polygons below the crest; N given fall lines (1 000 by
  default), 1.4 km long;
* a real DEM (``--dem``, e.g. the Tyrol 10 m DEM): 40 m source squares on
  its steepest cells (> 38 deg, 90 m apart), as few as make the pipeline
  trace and simulate N fall lines or more (no fall-line file: the pipeline
  traces them, ``trace_spacing_m = 50``).

Every line has one release point and 1 000 runs of a moderately fractured
1 m^3 block (tensile strength 3 MPa, ``--strength-mpa``), ``hard_rock`` ground,
the default (rough) model or the smooth one (``--smooth``). Such weak blocks
disintegrate on rough ground (docs/model.md §11) and cost several times what
12 MPa blocks cost. Each ``outputs.figures`` setting (false,
"auto", true by default) runs the same region in its own subprocess, in
interleaved rounds (``--repeat``). Printed per run: wall time, lines per
second and per second per core, and per line the seconds in the compiled
kernel vs everything else a line costs (packing, result assembly,
statistics, layer rows and figure on the worker; committing and writing it
in the main process; from ``PipelineReport.timings``), the per-line PNGs and
whether the overview map was drawn. Then each setting against figures off.

``--scaling`` adds, on the synthetic region with figures off, the speed-up
from 1 worker to all cores, the main process's and the workers' peak RSS
(VmHWM, sampled from /proc every 0.1 s) at 250 vs N lines, the hypervisor
steal time and a machine reference: the per-line work alone in one process,
then in two at once (how well the machine runs two CPU-bound processes,
which bounds the pipeline's speed-up). Prints figures; asserts nothing.

    python benchmarks/bench_region.py --lines 200                 # synthetic: figures false, auto, true
    python benchmarks/bench_region.py --dem DEM.tif --lines 100   # a real DEM, lines traced by the pipeline
    python benchmarks/bench_region.py --scaling --repeat 2        # + 1 worker vs all cores, memory (synthetic)
    python benchmarks/bench_region.py --dem DEM.tif --lines 100 --strength-mpa 12   # blocks that do not disintegrate

Measure on a quiet machine: the script prints the load average before each
run and waits (``--wait-quiet`` seconds, default 120) for it to drop below
0.5 first.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

CRS = "EPSG:32632"
X0, Y0, CELL = 600_000.0, 5_200_000.0, 10.0
WIDTH_M, HEIGHT_M = 2000.0, 1500.0
# The block and model of every line (``--strength-mpa``, ``--smooth``), set once by main().
SCENARIO = {"strength_mpa": 3.0, "smooth": False}


# --------------------------------------------------------------------------- the region


def build_region(folder: Path, n_lines: int, n_runs: int = 1000, seed: int = 1, figures=False) -> Path:
    """Write the DEM, sources, fall lines and pipeline config of the synthetic region; return the config path."""
    import geopandas as gpd
    import numpy as np
    import rasterio
    from affine import Affine
    from scipy import ndimage
    from shapely.geometry import LineString, box

    folder.mkdir(parents=True, exist_ok=True)
    if (folder / "fall_lines.gpkg").exists():  # the same region, another figures setting
        return _synthetic_config(folder, n_runs, figures)
    cols, rows = int(WIDTH_M / CELL), int(HEIGHT_M / CELL)
    _, ii = np.meshgrid(np.arange(cols) + 0.5, np.arange(rows) + 0.5)
    d = ii * CELL  # distance from the crest (north edge) [m]
    # Slope below the crest (tan 0.9 = 42 deg), cliff (68 deg), talus (33 deg), valley floor (3 deg).
    z = np.where(d < 100, 1800 - 0.9 * d,
                 np.where(d < 250, 1710 - 2.5 * (d - 100),
                          np.where(d < 750, 1335 - 0.65 * (d - 250), 1010 - 0.05 * (d - 750))))
    rng = np.random.default_rng(seed)
    z = z + 4.0 * ndimage.gaussian_filter(rng.normal(0.0, 6.0, z.shape), 3)
    with rasterio.open(folder / "dem.tif", "w", driver="GTiff", width=cols, height=rows, count=1, dtype="float32",
                       transform=Affine(CELL, 0, X0, 0, -CELL, Y0), crs=CRS) as dst:
        dst.write(z.astype("float32"), 1)
    sources = [box(X0 + x, Y0 - 95, X0 + x + 200, Y0 - 35) for x in np.arange(0, WIDTH_M, 200)]
    gpd.GeoDataFrame({"id": np.arange(1, len(sources) + 1)}, geometry=sources, crs=CRS).to_file(
        folder / "sources.gpkg", layer="sources")
    xs = np.linspace(40, WIDTH_M - 40, n_lines)
    lines = [LineString([(X0 + x, Y0 - 20), (X0 + x + rng.uniform(-20, 20), Y0 - 700),
                         (X0 + x + rng.uniform(-30, 30), Y0 - 1400)]) for x in xs]
    gpd.GeoDataFrame({"id": np.arange(1, n_lines + 1)}, geometry=lines, crs=CRS).to_file(
        folder / "fall_lines.gpkg", layer="fall_lines")
    return _synthetic_config(folder, n_runs, figures)


def _synthetic_config(folder: Path, n_runs: int, figures) -> Path:
    cfg = folder / f"region-{str(figures).lower()}.toml"
    dem, sources, lines = folder / "dem.tif", folder / "sources.gpkg", folder / "fall_lines.gpkg"
    inputs = f'dem = "{dem}"\nsources = "{sources}"\nfall_lines = "{lines}"'
    cfg.write_text(_config_text("region", inputs, n_runs, figures))
    return cfg


def _config_text(name: str, inputs: str, n_runs: int, figures, extra_outputs: str = "", fall_lines: str = "") -> str:
    fig = f'"{figures}"' if isinstance(figures, str) else str(bool(figures)).lower()
    sigma = SCENARIO["strength_mpa"]
    model = "\n[model]\nroughness = false\n" if SCENARIO["smooth"] else ""
    return f"""[run]
name = "{name}"
n_runs = {n_runs}
seed = 7

[inputs]
{inputs}
default_class = "hard_rock"

[fall_lines]
release_points = 1
{fall_lines}
[scenario]
volume_m3 = {{ mean = 1.0, std = 0.3 }}
rock_mass = "moderately_fractured"
tensile_strength_mpa = {{ mean = {sigma:g}, std = {sigma / 6:g} }}
{model}
[outputs]
figures = {fig}
{extra_outputs}"""


def steep_centres(dem_path: Path, margin_m: float, min_slope_deg: float = 38.0, gap_m: float = 90.0):
    """Cells steeper than ``min_slope_deg``, steepest first, at least ``gap_m`` apart: (CRS, [(x, y), ...])."""
    import numpy as np

    from rockfrag_gis.pipeline.io.rasters import read_dem

    dem = read_dem(dem_path)
    slope = dem.slope_grid_deg()
    xc, yc = (np.broadcast_to(a, slope.shape) for a in dem.cell_centres())
    ok = np.isfinite(slope) & (slope >= min_slope_deg)
    order = np.argsort(-np.where(ok, slope, -1.0), axis=None)[: int(ok.sum())]
    left, bottom, right, top = dem.bounds
    margin = 3 * dem.cell_size_m + margin_m
    picked: list[tuple[float, float]] = []
    for flat in order:
        x, y = float(xc.flat[flat]), float(yc.flat[flat])
        if not (left + margin < x < right - margin and bottom + margin < y < top - margin):
            continue
        if all((x - a) ** 2 + (y - b) ** 2 >= gap_m ** 2 for a, b in picked):
            picked.append((x, y))
    return dem.crs, picked


def build_dem_region(folder: Path, dem_path: Path, n_lines: int, n_runs: int = 1000, figures=False,
                     size_m: float = 40.0) -> Path:
    """Source squares on the steepest ground of a real DEM; the pipeline traces the fall lines.

    Squares of ``size_m`` centred on the cells of :func:`steep_centres`, as many as
    make the pipeline (``prepare``: traced, sampled, checked) simulate ``n_lines``
    lines or more (the fewest such, by bisection). Cached in ``folder``. Returns
    the config path for ``figures``.
    """
    import geopandas as gpd
    import numpy as np
    from shapely.geometry import box

    from rockfrag_gis.pipeline.config import load_config
    from rockfrag_gis.pipeline.preparation import prepare

    folder.mkdir(parents=True, exist_ok=True)
    sources = folder / "sources.gpkg"
    inputs = f'dem = "{dem_path}"\nsources = "{sources}"'

    def config(fig) -> Path:
        cfg = folder / f"region-{str(fig).lower()}.toml"
        cfg.write_text(_config_text("region", inputs, n_runs, fig, fall_lines="trace_spacing_m = 50\n"))
        return cfg

    if not (folder / "lines.txt").exists():
        logging.getLogger("rockfrag_gis").setLevel(logging.ERROR)  # the skipped lines of each trial
        crs, centres = steep_centres(dem_path, size_m)
        h = size_m / 2

        def count(k: int) -> int:
            gpd.GeoDataFrame({"id": np.arange(1, k + 1)}, geometry=[box(x - h, y - h, x + h, y + h)
                                                                    for x, y in centres[:k]], crs=crs).to_file(
                sources, layer="sources")
            return len(prepare(load_config(config(False))).tasks)

        lo, hi = 1, len(centres)
        if count(hi) < n_lines:
            raise SystemExit(f"{dem_path}: the {hi} steep sources give fewer than --lines {n_lines} fall lines")
        while lo < hi:
            mid = (lo + hi) // 2
            lo, hi = (mid + 1, hi) if count(mid) < n_lines else (lo, mid)
        (folder / "lines.txt").write_text(f"{count(lo)} fall lines from {lo} sources\n")
    return config(figures)


# --------------------------------------------------------------------------- one run (in a subprocess)


def _status_kb(pid: int, key: str) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def _cpu_ticks() -> tuple[int, int]:
    """(busy, steal) clock ticks of the whole machine so far, from /proc/stat."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    user, nice, system, idle, iowait, irq, softirq, steal = (v + [0] * 8)[:8]
    return user + nice + system + irq + softirq, steal


def child(config: Path, workers: int, out: Path) -> None:
    """Run the pipeline once and print one JSON line of measurements."""
    import psutil

    from rockfrag_gis.pipeline import run as pipeline

    peaks: dict[int, tuple[str, int]] = {}
    stop = threading.Event()

    def sample():
        me = psutil.Process()
        while not stop.is_set():
            for c in me.children(recursive=True):
                try:
                    kind = "worker" if "spawn_main" in " ".join(c.cmdline()) else "other"
                except psutil.Error:
                    continue
                hwm = _status_kb(c.pid, "VmHWM")
                if hwm:
                    peaks[c.pid] = (kind, max(hwm, peaks.get(c.pid, ("", 0))[1]))
            stop.wait(0.1)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    (busy0, steal0), cpu0 = _cpu_ticks(), os.times()
    t0 = time.perf_counter()
    report = pipeline.run_pipeline(config, out_path=out, overwrite=True, workers=workers)
    wall = time.perf_counter() - t0
    stop.set()
    sampler.join()
    cpu1, (busy1, steal1) = os.times(), _cpu_ticks()
    hz = os.sysconf("SC_CLK_TCK")
    ncpu = os.cpu_count() or 1
    ours = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system) + (cpu1.children_user - cpu0.children_user) + (
        cpu1.children_system - cpu0.children_system)
    print(json.dumps({
        "lines": report.n_lines, "skipped": len(report.skipped), "workers": workers, "wall_s": wall,
        "cpu_main_s": (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system),
        "cpu_workers_s": (cpu1.children_user - cpu0.children_user) + (cpu1.children_system - cpu0.children_system),
        "main_hwm_mb": _status_kb(os.getpid(), "VmHWM") / 1024,
        "workers_hwm_mb": sum(kb for kind, kb in peaks.values() if kind == "worker") / 1024,
        "n_workers_seen": sum(1 for kind, _ in peaks.values() if kind == "worker"),
        "steal_pct": 100.0 * (steal1 - steal0) / hz / max(wall * ncpu, 1e-9),
        # CPU used by other processes on the machine meanwhile (other users' jobs), of all cores.
        "others_pct": max(100.0 * ((busy1 - busy0) / hz - ours) / max(wall * ncpu, 1e-9), 0.0),
        "gpkg_mb": report.geopackage.stat().st_size / 2**20,
        # The main process's phases (PipelineReport.timings): prepare_s and finish_s are serial;
        # write_s is the background thread writing the layers while the lines run.
        **{k: report.timings[k] for k in ("prepare_s", "write_s", "finish_s", "simulate_s", "kernel_s",
                                          "line_jobs_s", "commit_s")},
        "line_figures": len(report.figures), "overview": report.overview_map is not None,
        "children_maxrss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024,
    }))


def child_lines(config: Path, n: int) -> None:
    """The per-line work alone (simulate, statistics, layer rows) on the first ``n`` lines; print its seconds.

    Two of these at once against one alone shows how well the machine itself runs
    two CPU-bound processes, whatever the pipeline does around them.
    """
    import math

    from rockfrag_gis.pipeline import jobs
    from rockfrag_gis.pipeline.config import load_config
    from rockfrag_gis.pipeline.preparation import prepare

    cfg = load_config(config)
    prepared = prepare(cfg)
    ctx = jobs.LineContext(
        run_name=cfg.run.name, station_spacing_m=cfg.outputs.station_spacing_m,
        stop_cap=max(math.ceil(cfg.outputs.stop_points_max / len(prepared.tasks)), 0), n_trajectories=0,
        figures=False, version=jobs.__version__, config_hash=cfg.hash())
    tasks = prepared.tasks[:n]
    jobs.line_job((ctx, tasks[0], prepared.profiles[tasks[0].index]))  # kernel cache loaded
    t = time.perf_counter()
    for task in tasks:
        jobs.line_job((ctx, task, prepared.profiles[task.index]))
    print(json.dumps({"seconds": time.perf_counter() - t}))


def machine_scaling(config: Path, n: int, wait_quiet: float) -> tuple[float, float, float]:
    """(one process alone [s], two at once [s, the slower], throughput ratio two/one)."""
    cmd = [sys.executable, __file__, "--child-lines", str(config), "--n", str(n)]

    def seconds(p):
        out, err = p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"benchmark run failed:\n{err}")
        return json.loads(out.strip().splitlines()[-1])["seconds"]

    _wait_quiet(wait_quiet)
    alone = seconds(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    _wait_quiet(wait_quiet)
    pair = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    both = max(seconds(p) for p in pair)
    return alone, both, 2 * alone / both


# --------------------------------------------------------------------------- driver


def _wait_quiet(limit_s: float, threshold: float = 0.5) -> float:
    t_end = time.monotonic() + limit_s
    load = os.getloadavg()[0]
    while load >= threshold and time.monotonic() < t_end:
        time.sleep(5)
        load = os.getloadavg()[0]
    return load


def measure(config: Path, workers: int, out: Path, wait_quiet: float) -> dict:
    """One pipeline run in a subprocess (after waiting for a quiet machine); its measurements."""
    load = _wait_quiet(wait_quiet)
    res = subprocess.run([sys.executable, __file__, "--child", str(config), "--workers", str(workers),
                          "--out", str(out)], capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"benchmark run failed:\n{res.stderr}")
    m = json.loads(res.stdout.strip().splitlines()[-1])
    m["load_before"] = load
    return m


def _row(m: dict) -> str:
    return (f"{m['lines']:>5d} {m['workers']:>3d} {m['wall_s']:>8.1f} {m['lines'] / m['wall_s']:>8.1f} "
            f"{m['cpu_main_s']:>7.1f} {m['cpu_workers_s']:>7.1f} {m['prepare_s']:>6.1f} {m['write_s']:>6.1f} "
            f"{m['finish_s']:>6.1f} "
            f"{m['main_hwm_mb']:>8.0f} {m['workers_hwm_mb']:>8.0f} {m['steal_pct']:>5.0f}% {m['others_pct']:>5.0f}% "
            f"{m['load_before']:>5.2f}")


def _figures_row(fig: str, m: dict, cores: int) -> str:
    line_s = m["line_jobs_s"] + m["commit_s"] + m["write_s"]
    n = max(m["lines"], 1)
    return (f"{fig:>7s} {m['lines']:>5d} {m['workers']:>3d} {m['wall_s']:>7.1f} {m['lines'] / m['wall_s']:>7.2f} "
            f"{m['lines'] / m['wall_s'] / m['workers']:>8.2f} {1e3 * m['kernel_s'] / n:>8.1f} "
            f"{1e3 * (line_s - m['kernel_s']) / n:>8.1f} {1e3 * (m['line_jobs_s'] - m['kernel_s']) / n:>7.1f} "
            f"{1e3 * (m['commit_s'] + m['write_s']) / n:>7.1f} {100 * (1 - m['kernel_s'] / max(line_s, 1e-9)):>6.1f}% "
            f"{m['line_figures']:>5d} {'yes' if m['overview'] else 'no':>4s} {m['finish_s']:>5.1f} "
            f"{m['cpu_main_s'] + m['cpu_workers_s']:>6.1f} "
            f"{m['load_before']:>5.2f}")


def figures_table(configs: dict, workers: int, repeat: int, tmp: Path, wait_quiet: float) -> None:
    """Each figures setting on the same region, interleaved rounds; lines/s per core and the per-line split."""
    print("figures lines wrk  wall_s lines/s l/s/core kern_ms other_ms  wrk_ms main_ms nonkern  figs  map fin_s  "
          "cpu_s  load")
    runs: dict = {}
    for _ in range(repeat):
        for fig, cfg in configs.items():
            m = measure(cfg, workers, tmp / f"out-fig-{fig}", wait_quiet)
            runs.setdefault(fig, []).append(m)
            print(_figures_row(fig, m, workers), flush=True)
    print("(kern_ms: seconds in the compiled kernel per line; other_ms: the rest of a line's work per line: "
          "packing, result assembly, statistics, layer rows, figure on the worker, committing and writing it "
          "in the main process; wrk_ms: the part of other on the worker, main_ms: in the main process (commit and "
          "the writer thread); nonkern: other / (kernel + other); figs: per-line PNGs; map: overview map; fin_s: "
          "from the last line to the GeoPackage in place, with the overview map, serial; cpu_s: CPU seconds of "
          "the main process and its workers (less sensitive than wall time to other users' jobs); load: 1-min load "
          "average before the run)")
    if "false" in runs:
        base = runs["false"]
        for fig, ms in runs.items():
            if fig == "false":
                continue
            ratios = [m["wall_s"] / b["wall_s"] for m, b in zip(ms, base)]
            cpu = [(m["cpu_main_s"] + m["cpu_workers_s"]) / (b["cpu_main_s"] + b["cpu_workers_s"])
                   for m, b in zip(ms, base)]
            print(f"figures = {fig}: {min(m['wall_s'] for m in ms):.1f} s (best) vs figures off "
                  f"{min(m['wall_s'] for m in base):.1f} s: {min(m['wall_s'] for m in ms) / min(m['wall_s'] for m in base):.2f}x; "
                  f"per round {', '.join(f'{r:.2f}x' for r in ratios)}; CPU seconds per round "
                  f"{', '.join(f'{r:.2f}x' for r in cpu)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dem", type=Path, help="a real DEM (e.g. the Tyrol 10 m DEM): sources are drawn on its steep "
                                             "ground and the pipeline traces the fall lines; default: the synthetic "
                                             "valley flank")
    ap.add_argument("--lines", type=int, default=1000, help="fall lines (default 1000)")
    ap.add_argument("--figures", default="false,auto,true",
                    help="outputs.figures settings to compare, comma-separated (default false,auto,true)")
    ap.add_argument("--workers", type=int, default=0, help="worker processes (default: all cores)")
    ap.add_argument("--scaling", action="store_true",
                    help="also the synthetic region's speed-up from 1 worker to all cores and its memory at "
                         "--small vs --lines lines (figures off)")
    ap.add_argument("--small", type=int, default=250, help="fall lines of the small region, for memory (default 250)")
    ap.add_argument("--runs", type=int, default=1000, help="runs per fall line (default 1000)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="rounds of all configurations, interleaved; the fastest of each is summarised")
    ap.add_argument("--wait-quiet", type=float, default=120.0,
                    help="seconds to wait for a load average below 0.5 before each run (default 120)")
    ap.add_argument("--scaling-lines", type=int, default=150,
                    help="lines per process of the machine-scaling reference (default 150; 0 skips it)")
    ap.add_argument("--strength-mpa", type=float, default=3.0,
                    help="mean tensile strength of the blocks [MPa] (default 3; std a sixth of it)")
    ap.add_argument("--smooth", action="store_true",
                    help="the smooth model ([model] roughness = false): the kernel's cost of the issue's first "
                         "measurements, where the per-line overhead weighs most")
    ap.add_argument("--child", metavar="CONFIG", help=argparse.SUPPRESS)
    ap.add_argument("--child-lines", metavar="CONFIG", help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(Path(args.child), args.workers, Path(args.out))
        return
    if args.child_lines:
        child_lines(Path(args.child_lines), args.n)
        return

    from rockfrag_gis.pipeline.executors import default_workers

    SCENARIO.update(strength_mpa=args.strength_mpa, smooth=args.smooth)
    cores = default_workers()
    workers = args.workers or cores
    settings = [f.strip().lower() for f in args.figures.split(",") if f.strip()]
    with tempfile.TemporaryDirectory(prefix="bench-region-") as tmp:
        tmp = Path(tmp)
        # A small run first: compiles / loads the kernel cache, so no measured run pays for it.
        measure(build_region(tmp / "warm", 10, 50), 1, tmp / "out-warm", 0)
        figs = {"false": False, "true": True, "auto": "auto"}
        if args.dem:
            configs = {f: build_dem_region(tmp / "dem", args.dem.resolve(), args.lines, args.runs, figs[f]) for f in settings}
            where = f"{args.dem.name}: {(tmp / 'dem' / 'lines.txt').read_text().strip()} (traced by the pipeline)"
        else:
            configs = {f: build_region(tmp / f"r{args.lines}", args.lines, args.runs, figures=figs[f])
                       for f in settings}
            where = f"synthetic {WIDTH_M / 1000:g} km x {HEIGHT_M / 1000:g} km valley flank, {args.lines} fall lines"
        print(f"{where}; {args.runs} runs per fall line, release_points = 1, moderately fractured blocks "
              f"(tensile strength {args.strength_mpa:g} MPa), {'smooth' if args.smooth else 'rough'} model; "
              f"{workers} workers on {cores} cores; rockfrag_gis from {Path(__file__).parents[1]}")
        figures_table(configs, workers, args.repeat, tmp, args.wait_quiet)
        if args.scaling and not args.dem:
            scaling(args, cores, tmp)


def scaling(args, cores: int, tmp: Path) -> None:
    """1 worker vs all cores and memory at two sizes, figures off (the synthetic region)."""
    big = build_region(tmp / f"r{args.lines}", args.lines, args.runs)
    small = build_region(tmp / f"r{args.small}", args.small, args.runs)
    print(f"region {WIDTH_M / 1000:g} km x {HEIGHT_M / 1000:g} km, {args.runs} runs per fall line, "
          f"release_points = 1, figures off; {cores} cores; rockfrag_gis from {Path(__file__).parents[1]}")
    print("lines wrk   wall_s  lines/s  cpu_main cpu_wrk prep_s write_s fin_s  main_MB  wrk_MB steal others  load")
    runs: dict = {}
    machine = []
    # Interleaved (1 worker, all cores, 1 worker, ...): the speed of a shared VM drifts over
    # minutes, so only runs made close together are compared.
    for r in range(args.repeat):
        if cores > 1 and args.scaling_lines > 0:
            machine.append(machine_scaling(small, min(args.scaling_lines, args.small), args.wait_quiet))
            a, b, ratio = machine[-1]
            print(f"machine reference: per-line work of {min(args.scaling_lines, args.small)} lines, one process "
                  f"{a:.1f} s, two at once {b:.1f} s each: {ratio:.2f}x the throughput of one", flush=True)
        for lines, cfg in ((args.lines, big), (args.small, small)):
            for w in sorted({1, cores}):
                m = measure(cfg, w, tmp / f"out-{lines}-{w}", args.wait_quiet)
                runs.setdefault((lines, w), []).append(m)
                print(_row(m), flush=True)
    print("(cpu_main: CPU s of the main process; cpu_wrk: of its worker processes; prep_s: reading the inputs "
          "and building the profiles, serial; write_s: the main process's background thread appending the "
          "finished lines to the GeoPackage, overlapping the simulation; fin_s: from the last line to the "
          "GeoPackage in place (last batch, styles, metadata, rename), serial; MB: peak RSS, VmHWM, main "
          "process and the sum over workers; steal: CPU "
          "taken by the hypervisor during the run, of all cores; others: CPU used by other processes during "
          "the run, of all cores; load: 1-min load average before the run)")
    best = {k: min(v, key=lambda m: m["wall_s"]) for k, v in runs.items()}
    for lines in (args.lines, args.small):
        if cores == 1:
            break
        one, many = best[(lines, 1)], best[(lines, cores)]
        pairs = [a["wall_s"] / b["wall_s"] for a, b in zip(runs[(lines, 1)], runs[(lines, cores)])]
        print(f"{lines} lines: speed-up 1 -> {cores} workers {one['wall_s'] / many['wall_s']:.2f}x on the best "
              f"runs (wall {one['wall_s']:.1f} s -> {many['wall_s']:.1f} s, {one['lines'] / one['wall_s']:.1f} -> "
              f"{many['lines'] / many['wall_s']:.1f} lines/s); per pair of runs made together: "
              f"{', '.join(f'{x:.2f}x' for x in pairs)}; CPU s {one['cpu_main_s']:.0f} -> "
              f"{many['cpu_main_s'] + many['cpu_workers_s']:.0f}; serial part in the main process "
              f"{many['prepare_s'] + many['finish_s']:.1f} s")
    if machine:
        print(f"machine reference (the bound for the speed-up before the pipeline's serial parts): "
              f"{', '.join(f'{m[2]:.2f}x' for m in machine)}")
    for w in sorted({1, cores}):
        a, b = best[(args.small, w)], best[(args.lines, w)]
        per_line_main = (b["main_hwm_mb"] - a["main_hwm_mb"]) / max(args.lines - args.small, 1) * 1024
        print(f"memory, {w} worker(s): main {a['main_hwm_mb']:.0f} MB at {args.small} lines -> "
              f"{b['main_hwm_mb']:.0f} MB at {args.lines} lines ({per_line_main:.0f} kB per extra line; the "
              f"GeoPackage is {b['gpkg_mb']:.0f} MB); workers {a['workers_hwm_mb']:.0f} MB -> "
              f"{b['workers_hwm_mb']:.0f} MB")
    every = [m for v in runs.values() for m in v]
    worst = max(m["steal_pct"] for m in every)
    others = max(m["others_pct"] for m in every)
    if worst > 10 or others > 10 or max(m["load_before"] for m in every) >= 0.5:
        print(f"WARNING: the machine was not quiet (steal up to {worst:.0f} %, other processes up to "
              f"{others:.0f} % of the cores, load before a run up to "
              f"{max(m['load_before'] for m in every):.2f}): wall times and speed-ups are not reliable; "
              f"compare runs made together and the machine reference, or re-run when it is quiet")


if __name__ == "__main__":
    main()
