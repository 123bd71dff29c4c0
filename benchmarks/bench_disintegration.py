"""Weak blocks on rough stiff ground: the share of the released mass ground to fines, by tensile strength.

Eq. 2 of docs/model.md grows with d_eq^3, as the kinetic energy does, so the
normal impact speed that breaks a piece does not depend on its size: a
fragment breaks at the same impacts as the block it came from. Where pieces
keep impacting (rough ground, docs/model.md §11) a block that breaks once
therefore tends to break again and again until its pieces are lighter than
m_th (fines). This script shows that step on one slope: a 1 m^3 moderately
fractured cube (Y_B = 50 GPa) released on 300 m at 45 deg then 400 m at
37 deg of rough hard rock (Y_s = 50 GPa, asperities 0.15 +- 0.05 m), a 10 m
drop over the last 200 m; the slope of
``tests/test_reliability.py::test_blocks_ground_to_fines_are_flagged``.
Printed per tensile strength, rough and smooth: fines [% of the released
mass], pieces per run, runout P95 [m], seconds. ``--m-th-kg`` adds, on rough
ground, what a larger smallest fragment kept (m_th; default 0.1 % of the
block, 2.65 kg) changes: the cost, the runout and the energy P95. Asserts nothing.

    python benchmarks/bench_disintegration.py            # 200 runs each
    python benchmarks/bench_disintegration.py --runs 1000 --m-th-kg 26.5,265
"""

from __future__ import annotations

import argparse
import time
import warnings

from rockfrag_gis import Block, ModelOptions, Normal, Profile, Release, Substrate, simulate
from rockfrag_gis.errors import FinesWarning


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200, help="runs per case (default 200)")
    ap.add_argument("--strengths-mpa", default="2,3,5,8,12,20", help="tensile strengths [MPa], comma-separated")
    ap.add_argument("--m-th-kg", default="", help="larger m_th values [kg] to compare, comma-separated")
    args = ap.parse_args()
    rock = Substrate(cor_n0=0.65, cor_t=0.85, friction_angle=8.0, youngs_modulus=50e9, roughness=Normal(0.15, 0.05))
    slope = Profile([0.0, 300.0, 700.0, 900.0], [700.0, 400.0, 100.0, 90.0], rock)
    print(f"{args.runs} runs per case; 1 m^3 moderately fractured cube, Y_B = 50 GPa, on rough hard rock (Y_s = 50 GPa)")
    strengths = [float(s) for s in args.strengths_mpa.split(",")]
    print("model  sigma_t_MPa  m_th_kg  fines_%  pieces/run  runout_p95_m  e_p95_max_kj  seconds")
    for rough in (True, False):
        for sigma_mpa in strengths:
            _row(slope, args.runs, rough, sigma_mpa, None)
    for m_th in (float(m) for m in args.m_th_kg.split(",") if m.strip()):
        for sigma_mpa in strengths:
            _row(slope, args.runs, True, sigma_mpa, m_th)


def _row(slope, runs: int, rough: bool, sigma_mpa: float, m_th_kg) -> None:
    block = Block(volume=1.0, rock_mass="moderately_fractured", tensile_strength=sigma_mpa * 1e6,
                  youngs_modulus=50e9, m_th=m_th_kg)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FinesWarning)  # the table says it
        res = simulate(slope, block, Release(x=1.0, height=1.0), runs, seed=3, options=ModelOptions(roughness=rough))
    s = res.summary
    m_th = f"{m_th_kg:g}" if m_th_kg is not None else "default"
    print(f"{'rough' if rough else 'smooth':>6s} {sigma_mpa:>11g} {m_th:>8s} {100 * s['fines_share']:>8.1f} "
          f"{len(res.pieces) / runs:>11.1f} {s['runout_p95_m']:>13.0f} {s['e_p95_kj']:>13.0f} "
          f"{time.perf_counter() - t0:>8.2f}")


if __name__ == "__main__":
    main()
