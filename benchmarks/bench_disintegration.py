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
mass], pieces per run, runout P95 [m], seconds. Asserts nothing.

    python benchmarks/bench_disintegration.py            # 200 runs each
    python benchmarks/bench_disintegration.py --runs 1000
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
    args = ap.parse_args()
    rock = Substrate(cor_n0=0.65, cor_t=0.85, friction_angle=8.0, youngs_modulus=50e9, roughness=Normal(0.15, 0.05))
    slope = Profile([0.0, 300.0, 700.0, 900.0], [700.0, 400.0, 100.0, 90.0], rock)
    print(f"{args.runs} runs per case; 1 m^3 moderately fractured cube, Y_B = 50 GPa, on rough hard rock (Y_s = 50 GPa)")
    print("model  sigma_t_MPa  fines_%  pieces/run  runout_p95_m  seconds")
    for rough in (True, False):
        for sigma_mpa in (float(s) for s in args.strengths_mpa.split(",")):
            block = Block(volume=1.0, rock_mass="moderately_fractured", tensile_strength=sigma_mpa * 1e6,
                          youngs_modulus=50e9)
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", FinesWarning)  # the table says it
                res = simulate(slope, block, Release(x=1.0, height=1.0), args.runs, seed=3,
                               options=ModelOptions(roughness=rough))
            s = res.summary
            print(f"{'rough' if rough else 'smooth':>6s} {sigma_mpa:>11g} {100 * s['fines_kg'] / s['released_mass_kg']:>8.1f} "
                  f"{len(res.pieces) / args.runs:>11.1f} {s['runout_p95_m']:>13.0f} {time.perf_counter() - t0:>8.2f}")


if __name__ == "__main__":
    main()
