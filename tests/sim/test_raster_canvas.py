"""The fixed-point raster canvas: the view radius, the exact 2×2 reduction, and the polygon
vertices that cannot change a pixel."""

from __future__ import annotations

import math

import cv2
import numpy as np

from rad2cli.sim.raster_canvas import FINE_VALUE, ONE, SHIFT, fill_vertices, reduction, view_radius
from rad2cli.sim.types import BEVConfig


def test_dropped_polygon_vertices_change_no_pixel():
    """OpenCV's own fill of random polygons (several per call, crossing the canvas, wrapping
    around it, vertices on exact rows) with and without the vertices fill_vertices drops."""
    rng = np.random.default_rng(2)
    H, W = 48, 40
    dropped = 0
    for _ in range(3000):
        polys = []
        for _ in range(rng.integers(1, 4)):
            n = int(rng.integers(3, 40))
            if rng.random() < 0.5:  # a random walk
                pts = np.cumsum(rng.normal(0, rng.uniform(2, 30), (n, 2)), 0) + rng.uniform(-30, 80, 2)
            else:  # a star around a centre
                ang, r = np.sort(rng.uniform(0, 2 * np.pi, n)), rng.uniform(5, 150, n)
                pts = np.stack([np.cos(ang) * r, np.sin(ang) * r], -1) + rng.uniform(-30, 80, 2)
            if rng.random() < 0.3:
                pts = np.round(pts)  # rows exactly on pixel centres, horizontal edges
            polys.append(np.rint(pts * 16).astype(np.int32))
        kept = []
        for p in polys:
            idx = np.arange(len(p))
            use = fill_vertices(p[:, 1], np.roll(idx, 1), np.roll(idx, -1), H)
            dropped += int((~use).sum())
            if use.any():
                kept.append(np.ascontiguousarray(p[use]))
        full, fewer = np.zeros((H, W), np.uint8), np.zeros((H, W), np.uint8)
        cv2.fillPoly(full, polys, 255, cv2.LINE_8, 4)
        if kept:
            cv2.fillPoly(fewer, kept, 255, cv2.LINE_8, 4)
        np.testing.assert_array_equal(fewer, full)
    assert dropped > 10_000


def test_constants_and_view_radius():
    assert (SHIFT, ONE, FINE_VALUE) == (4, 16, 64)
    # default view: 96 rows ahead, 64 columns to a side at 0.5 m: the far corner is hypot(48, 32) m away
    assert view_radius(BEVConfig()) == math.hypot(48.0, 32.0) + 10.0
    small = BEVConfig(resolution_m=1.0, height_px=10, width_px=6, ego_row_px=2.0, ego_col_px=1.0)
    assert view_radius(small) == math.hypot(8.0, 5.0) + 10.0  # the far sides: 8 rows below, 5 columns right


def test_reduction_gives_the_coverage_code_of_one_area_resize():
    """F = 2, 4, 8: value 64 halved j times; other F: one INTER_AREA of a 255 canvas. For
    every count n of covered fine pixels in an F × F block, the halvings scaled by 255/64
    give round(255 n / F²), what one INTER_AREA resize of the 255 canvas gives."""
    assert [reduction(F) for F in (1, 2, 3, 4, 8, 16)] == [(255, 0), (64, 1), (255, 0), (64, 2), (64, 3), (255, 0)]
    rng = np.random.default_rng(0)
    for F in (2, 4, 8):
        value, j = reduction(F)
        for n in range(F * F + 1):
            cover = np.zeros(F * F, np.uint8)
            cover[rng.permutation(F * F)[:n]] = 1
            fine = cover.reshape(F, F) * np.uint8(value)
            for _ in range(j):
                fine = cv2.resize(fine, (fine.shape[1] // 2, fine.shape[0] // 2), interpolation=cv2.INTER_AREA)
            code = cv2.convertScaleAbs(fine, alpha=255.0 / FINE_VALUE)
            direct = cv2.resize(cover.reshape(F, F) * np.uint8(255), (1, 1), interpolation=cv2.INTER_AREA)
            assert int(code[0, 0]) == int(direct[0, 0]) == round(255 * n / F**2), (F, n)


def test_fill_vertices_by_hand():
    """Rows round as OpenCV does ((y + 8) >> 4): y = −8 is row 0 (inside), y = −9 row −1
    (above). A vertex is kept when it or a neighbour is on another side of the canvas."""
    H = 10
    # sides: inside (row 0), above (row -1), above, above, below, inside (row 9), below (row 10)
    y = np.array([-8, -9, -200, -300, 400 * ONE, 10 * ONE - 9, 10 * ONE - 8])
    idx = np.arange(len(y))  # one polygon 0 -> 1 -> ... -> 6 -> 0
    got = fill_vertices(y, np.roll(idx, 1), np.roll(idx, -1), H)
    # only vertex 2 has both neighbours on its own side (above); 3 goes on to 4 below
    assert got.tolist() == [True, True, False, True, True, True, True]
    above = np.array([-100, -200, -300, -400, -500])  # wholly above: nothing can change a pixel
    i = np.arange(5)
    assert not fill_vertices(above, np.roll(i, 1), np.roll(i, -1), H).any()
    # a polygon reaching into the canvas from above: only the far vertex 2 (both neighbours above) goes
    y = np.array([3 * ONE, -100, -2000, -100])
    i = np.arange(4)
    assert fill_vertices(y, np.roll(i, 1), np.roll(i, -1), H).tolist() == [True, True, False, True]
