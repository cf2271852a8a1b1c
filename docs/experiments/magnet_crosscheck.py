"""The magnet force law against its references, and what the scene's centre-line force misses.

python docs/experiments/magnet_crosscheck.py
prints (about 1 min):
1. coaxial discs (N42; 6 x 3, 8 x 3, 10 x 5 and the default 10 x 2 mm) at face gaps of
   0-20 mm: the curve the scene uses (``surface-charge``, magpylib's exact field integrated
   over the partner's pole faces) and magpylib-force's meshed dipoles, each as its largest
   relative difference from Vokoun et al.'s closed form;
2. a 6 x 3 mm N42 pair at 1 mm face gap, the second magnet shifted sideways by 1-4 mm:
   magpylib's sideways (restoring) and axial force against what the scene applies, the
   coaxial curve at the centre distance acting along the line between the centres.
README's "Modelling choices" (Magnets) quotes both.
"""

from __future__ import annotations

import math

import numpy as np

from mjcf_builder import magnetics as mg

GAPS_M = (0.0, 0.0005, 0.001, 0.002, 0.005, 0.010, 0.020)
DISCS_M = ((0.006, 0.003), (0.008, 0.003), (0.010, 0.005), (0.010, 0.002))


def coaxial() -> None:
    print("1. coaxial discs, N42: largest |F / closed form - 1| over gaps 0-20 mm")
    print(f"{'disc (mm)':>10} {'surface-charge':>15} {'magpylib-force':>15} {'(from 0.5 mm on)':>17}")
    for dia, th in DISCS_M:
        spec = mg.MagnetSpec("disc", dia, th, "N42")
        closed = mg.closed_form_axial_force(spec, GAPS_M)
        charge = mg.force_curve(spec, GAPS_M, method="surface-charge")
        meshed = mg.force_curve(spec, GAPS_M, method="magpylib-force")
        rel_c, rel_m = np.abs(charge / closed - 1), np.abs(meshed / closed - 1)
        print(f"{dia * 1e3:>4.0f} x {th * 1e3:<3.0f} {rel_c.max():>15.1e} {rel_m.max():>14.2%}"
              f" {rel_m[1:].max():>16.2%}")


def sideways(gap_m: float = 0.001) -> None:
    spec = mg.MagnetSpec("disc", 0.006, 0.003, "N42")
    print(f"\n2. 6 x 3 mm N42 at {gap_m * 1e3:.0f} mm face gap, shifted sideways: magpylib vs the scene's"
          " centre-line force")
    print(f"{'shift (mm)':>10} {'sideways (N)':>13} {'scene':>7} {'ratio':>6}"
          f" {'axial (N)':>10} {'scene':>7} {'ratio':>6}")
    axis = gap_m + spec.thickness_m  # centre distance along the axis
    for s in (0.001, 0.002, 0.003, 0.004):
        side = mg.lateral_force(spec, gap_m, s)
        axial = mg.force_curve(spec, [gap_m], s)[0]
        r = math.hypot(axis, s)
        pull = mg.force_curve(spec, [r - spec.thickness_m])[0]  # what the tendon applies, along the line
        side_scene, axial_scene = pull * s / r, pull * axis / r
        print(f"{s * 1e3:>10.0f} {side:>13.3f} {side_scene:>7.3f} {side_scene / side:>6.2f}"
              f" {axial:>10.3f} {axial_scene:>7.3f} {axial_scene / axial:>6.2f}")


if __name__ == "__main__":
    coaxial()
    sideways()
