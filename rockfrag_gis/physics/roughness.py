"""Slope roughness and rolling: small compiled helpers of the rough-contact model.

The extension is described in ``docs/model.md §11``. In short, a substrate
has an asperity height h [m] (mean and std, sampled at every rough contact) and a
piece of equivalent-sphere diameter d_eq (radius r = d_eq / 2) meets it as:

* **tilted contact face** (CRSP/RocFall/PlatRock-like): at every impact on rough
  ground the face is tilted by delta ~ Uniform(-delta_max, delta_max),
  delta_max = min(atan(h / r), DELTA_MAX); a face the incoming velocity would not
  reach (delta < -impact angle) is mirrored (delta -> |delta|). Restitution and the
  fragmentation check use the components on the tilted face; the rebound is
  rotated back onto the segment;
* **climb bound**: the extra normal speed the tilt adds to the rebound is at most
  v_h = sqrt(2 g h cos(beta)) (an asperity of height h lifts the piece by about h),
  and a piece left sliding slower than v_h stays trapped behind the asperity;
* **asperities while rolling**: a sliding/rolling piece meets asperities as a
  Poisson process in the distance travelled along the slope, rate
  2 h / d_eq^2 per metre (mean spacing d_eq^2 / (2 h) = d_eq * r / h); every
  asperity is a real impact with a tilted face.

Everything here is a plain function of scalars (numba, inlined into the kernel).
"""

from __future__ import annotations

import math

import numba as nb

from . import rng

DELTA_MAX_DEG = 45.0          # cap of the tilt spread (an asperity as tall as the piece's radius)
DELTA_MAX = DELTA_MAX_DEG * math.pi / 180.0
INF = float("inf")


@nb.njit(cache=True, inline="always")
def max_tilt(h, r_eq):
    """Largest tilt angle [rad] of the contact face: min(atan(h / r), DELTA_MAX)."""
    if h <= 0.0:
        return 0.0
    return min(math.atan(h / r_eq), DELTA_MAX)


@nb.njit(cache=True, inline="always")
def sample_height(st, h_mean, h_sd):
    """The asperity height met at one contact: Normal(mean, sd) truncated to (0, inf)."""
    return rng.truncated_normal(st, h_mean, h_sd, 0.0, INF)


@nb.njit(cache=True, inline="always")
def tilt(u, h, r_eq, vt, vnb):
    """Tilt angle delta [rad] from one uniform draw u in (0, 1), mirrored so the face is hit.

    ``vt`` is the signed tangential speed along the segment, ``vnb`` >= 0 the normal speed
    into it. delta > 0 turns the face towards the incoming piece.
    """
    d = max_tilt(h, r_eq) * (2.0 * u - 1.0)
    if vnb * math.cos(d) + abs(vt) * math.sin(d) <= 0.0:
        d = -d
    return d


@nb.njit(cache=True, inline="always")
def to_face(vt, vnb, delta):
    """(vt', vn') of the incoming velocity on the face tilted by delta towards the motion.

    vn' = vnb cos(delta) + |vt| sin(delta) (> 0 into the face),
    vt' = vt cos(delta) - sgn(vt) vnb sin(delta).
    """
    sg = 1.0 if vt >= 0.0 else -1.0
    c = math.cos(delta)
    s = math.sin(delta)
    return vt * c - sg * vnb * s, vnb * c + abs(vt) * s


@nb.njit(cache=True, inline="always")
def from_face(vt_a, vn_a, delta, sg):
    """Rotate a rebound (vt_a, vn_a) on the tilted face back onto the segment: (t, n).

    ``sg`` is the sign of the incoming tangential speed (the tilt direction).
    """
    c = math.cos(delta)
    s = math.sin(delta)
    return vt_a * c - sg * vn_a * s, sg * vt_a * s + vn_a * c


@nb.njit(cache=True, inline="always")
def climb_speed(g, h, inv_cos):
    """v_h = sqrt(2 g h cos(beta)) of an asperity of height h on a segment with 1/cos(beta) = inv_cos."""
    return math.sqrt(2.0 * g * h / inv_cos)


@nb.njit(cache=True, inline="always")
def bound_rebound(n, n_smooth, v_h):
    """Cap the rebound normal speed n at what the smooth face gives plus the climb speed v_h."""
    cap = n_smooth + v_h
    return cap if n > cap else n


@nb.njit(cache=True, inline="always")
def asperity_rate(h_mean, d_eq):
    """Asperities met per metre rolled: 2 h / d_eq^2 (0 on smooth ground)."""
    return 2.0 * h_mean / (d_eq * d_eq)


@nb.njit(cache=True, inline="always")
def draw_clock(st):
    """A fresh Exp(1) 'distance clock' to the next asperity (consumed at asperity_rate per metre)."""
    return -math.log(rng.uniform(st))
