import numpy as np

from rad2cli.geometry import polyline_arclength, project_to_polylines


def _curvy_lines(B=6, R=200, seed=0):
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 100.0, R)
    lines = np.stack([s * np.cos(0.01 * s[None] * rng.uniform(-1, 1, (B, 1))),
                      10.0 * np.sin(s[None] / rng.uniform(15, 40, (B, 1)))], -1)
    lines[:, -20:] = lines[:, -21:-20]  # padded by repeating the last point
    return lines


def test_windowed_projection_matches_exact_and_known_answer():
    lines = _curvy_lines()
    B, R = lines.shape[:2]
    rng = np.random.default_rng(1)
    at = lines[np.arange(B)[:, None], rng.integers(0, R, (B, 15))]
    pts = at + rng.normal(0.0, 1.0, at.shape)
    exact = project_to_polylines(pts, lines)
    arc = np.stack([polyline_arclength(l) for l in lines])
    for fast in (project_to_polylines(pts, lines, window=3),
                 project_to_polylines(pts, lines, window=3, arc_length=arc)):
        np.testing.assert_allclose(fast[0], exact[0], atol=1e-9)
        np.testing.assert_allclose(fast[1], exact[1], atol=1e-9)
    # known answer on a straight line: 4 m along, 1.5 m to the right; past the end clamps
    line = np.array([[[0.0, 0.0], [2.0, 0.0], [10.0, 0.0], [10.0, 0.0]]])
    arc, lat = project_to_polylines(np.array([[[4.0, -1.5], [12.0, 2.0]]]), line, window=1)
    np.testing.assert_allclose(arc, [[4.0, 10.0]])
    np.testing.assert_allclose(lat, [[-1.5, np.hypot(2.0, 2.0)]])
