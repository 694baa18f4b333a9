"""One rasterising job: samples of any clips drawn on one fine canvas, a channel at a time
(:func:`rad2cli.sim.raster.rasterize_samples` runs it, split across the thread pool)."""

from __future__ import annotations

import math

import cv2
import numpy as np

from rad2cli.geometry import box_corners
from rad2cli.sim.bev_codec import OCCUPANCY_CHANNELS, VEL_SCALE, VEL_ZERO, VELOCITY_CHANNELS
from rad2cli.sim.raster_canvas import FINE_VALUE, ONE, SHIFT, fill_vertices, reduction, view_radius
from rad2cli.sim.raster_map import ClipMap
from rad2cli.sim.signals import STOP
from rad2cli.sim.types import AGENT_KINDS

_VEHICLE_KINDS = (AGENT_KINDS.index("vehicle"), AGENT_KINDS.index("static"))
_VRU_KINDS = (AGENT_KINDS.index("pedestrian"), AGENT_KINDS.index("cyclist"))


class RasterJob:
    """Draws samples order[lo:hi] of one :func:`~rad2cli.sim.raster.rasterize_samples` call
    on one fine canvas (a channel at a time); the coordinate maths of all its samples is
    done at once."""

    def __init__(self, scene, cfg, style, prepared, ci, order, scene_idx, ts, poses, out):
        self.scene, self.cfg, self.style, self.prepared = scene, cfg, style, prepared
        self.order, self.scene_idx, self.ts, self.poses, self.out = order, scene_idx, ts, poses, out
        self.F = F = max(int(style.supersample), 1)
        occ = sorted((ci[c], c) for c in cfg.channels if c in OCCUPANCY_CHANNELS)
        self.rows = [r for r, _ in occ]  # output channel of each occupancy channel, in drawing order
        self.pos = {c: p for p, (_, c) in enumerate(occ)}  # name -> position in that order
        self.vel = [ci[n] if n in ci else None for n in VELOCITY_CHANNELS]
        self.sig = self.pos.get("signal_stop")
        self.radius = view_radius(cfg)
        res = cfg.resolution_m  # the view (ego frame, m) and how far beyond it a line can reach into it
        self.view = (((cfg.ego_row_px - cfg.height_px) * res, cfg.ego_row_px * res),
                     ((cfg.ego_col_px - cfg.width_px) * res, cfg.ego_col_px * res))
        widest = max(style.line_width_px, style.route_width_px, 2 * style.lane_half_width_m / res)  # px
        self.reach = (widest + 2) * res + 1.0
        self.value, self.halvings = reduction(F)
        self.code_scale = 255.0 / FINE_VALUE  # see reduction
        contiguous = bool(self.rows) and self.rows == list(range(self.rows[0], self.rows[0] + len(self.rows)))
        self.code_block = (self.rows[0], self.rows[-1] + 1) if self.halvings and contiguous else None

    def _to_px(self, pts: np.ndarray, c: np.ndarray, sn: np.ndarray, x0: np.ndarray, y0: np.ndarray,
               F: int) -> np.ndarray:
        """World points (..., 2) seen from poses with cos, sin and position x0, y0 (broadcast
        to (...)) -> fixed-point (1/16 px) OpenCV (col, row) pixels (..., 2) on a canvas ``F``
        times finer (its pixel centres at ``(u + 0.5) F - 0.5``): ego frame x = c dx + s dy,
        y = -s dx + c dy; col = ego_col - y / res, row = ego_row - x / res."""
        cfg = self.cfg
        dx = pts[..., 0] - x0
        dy = pts[..., 1] - y0
        res = cfg.resolution_m
        out = np.empty(dx.shape + (2,), np.int32)
        for d, (a, b, ego) in enumerate(((-sn, c, cfg.ego_col_px), (c, sn, cfg.ego_row_px))):
            local = a * dx  # d = 0: ego-frame y = -s dx + c dy -> column; d = 1: x = c dx + s dy -> row
            local += b * dy
            px = ego - local / res
            if F != 1:
                px += 0.5
                px *= F
                px -= 0.5
            px *= ONE
            np.rint(px, out=px)
            out[..., d] = px
        return out

    def _map_draws(self, cms: list[ClipMap], c, sn, poses, Hf: int, Wf: int) -> list[dict]:
        """Per sample, canvas position -> [(fill, thickness, pieces)] of the map layers it draws.

        Polygons: without the vertices that cannot change a pixel (:func:`fill_vertices`).
        Lines: chunks whose bounding circle misses the view (widened by more than any line's
        half width) are skipped. The points of all samples' polygons and other chunks are
        moved into their pixel frames in one transform; each line is drawn as its runs of
        segments that can touch the canvas (a segment wholly beyond one canvas edge by more
        than the half width draws nothing; OpenCV draws a thick polyline as the union of
        per-segment quads and per-vertex discs, so the runs draw the same pixels)."""
        n = len(cms)
        K = [len(cm.lo) for cm in cms]
        rep = np.repeat(np.arange(n), K)
        centre = np.concatenate([cm.centre for cm in cms])
        dx, dy = centre[:, 0] - poses[rep, 0], centre[:, 1] - poses[rep, 1]
        cr, sr = c[rep], sn[rep]
        ex, ey = cr * dx + sr * dy, cr * dy - sr * dx  # chunk centres in the ego frame (m)
        r = np.concatenate([cm.radius for cm in cms]) + self.reach
        (x0, x1), (y0, y1) = self.view
        ok = (ex > x0 - r) & (ex < x1 + r) & (ey > y0 - r) & (ey < y1 + r)
        kept = np.flatnonzero(ok)
        parts, counts = [], np.zeros(n, np.int64)
        local = np.zeros(0, np.int64)
        if kept.size:
            lo = np.concatenate([cm.lo for cm in cms])[kept]
            # a kept chunk's last point is the next one's first when that one is kept too
            # (a clip's last chunk does not continue, so this never reaches the next sample)
            cont = np.concatenate([cm.cont for cm in cms])[kept] & ok[np.minimum(kept + 1, len(ok) - 1)]
            lens = np.concatenate([cm.hi for cm in cms])[kept] - lo + ~cont
            ends = np.cumsum(lens)
            local = np.arange(int(ends[-1])) + np.repeat(lo - (ends - lens), lens)  # point rows in each clip
            counts = np.bincount(rep[kept], weights=lens, minlength=n).astype(np.int64)
            bounds = np.cumsum(np.concatenate([[0], counts])).tolist()
            parts = [np.take(cm.rec, local[bounds[j]:bounds[j + 1]], axis=0) for j, cm in enumerate(cms)]
        fparts = self._fill_points(cms, c, sn, poses)
        fill_counts = [len(f) for f in fparts]
        nl = len(local)
        if nl + sum(fill_counts) == 0:
            return [{} for _ in cms]
        rec = np.concatenate(parts + fparts)
        owner = np.concatenate([np.repeat(np.arange(n), counts), np.repeat(np.arange(n), fill_counts)])
        px = self._to_px(rec[:, :2], c[owner], sn[owner], poses[owner, 0], poses[owner, 1], self.F)
        draws = [{} for _ in cms]
        if len(px) > nl:  # polygons: the kept points of each, in order
            poly_off = np.cumsum([0] + [len(cm.fill_polys) for cm in cms[:-1]])
            pid = rec[nl:, 2].astype(np.int64) + np.repeat(poly_off, fill_counts)  # polygons numbered across samples
            starts = np.flatnonzero(np.concatenate([[True], pid[1:] != pid[:-1]]))
            ends = np.append(starts[1:], len(pid))
            prev, nxt = np.arange(len(pid)) - 1, np.arange(len(pid)) + 1
            prev[starts], nxt[ends - 1] = ends - 1, starts
            useful = fill_vertices(px[nl:, 1], prev, nxt, Hf)
            polys = [(j, li) for j, cm in enumerate(cms) for li, _, _ in cm.fill_polys]
            for a, b, g in zip(starts.tolist(), ends.tolist(), pid[starts].tolist()):
                q = px[nl + a:nl + b][useful[a:b]]
                if len(q):
                    j, li = polys[g]
                    draws[j].setdefault(li, []).append(q)
        if nl:
            x, y, m = px[:nl, 0], px[:nl, 1], rec[:nl, 2]
            code = rec[:nl, 3].astype(np.int64)
            side = (x < -m).view(np.uint8) | ((x > (Wf - 1) * ONE + m).view(np.uint8) << 1)
            side |= (y < -m).view(np.uint8) << 2
            side |= (y > (Hf - 1) * ONE + m).view(np.uint8) << 3
            keep = np.zeros(nl + 1, np.int8)  # [g + 1]: segment g -> g + 1 is drawn
            keep[1:-1] = (code[:-1] & 1).astype(bool) & (local[1:] == local[:-1] + 1) & (
                owner[1:nl] == owner[:nl - 1]) & ((side[:-1] & side[1:]) == 0)
            d = np.diff(keep)
            first = np.flatnonzero(d == 1)  # runs of drawn segments a .. b - 1: points a .. b
            for a, b, j, li in zip(first.tolist(), np.flatnonzero(d == -1).tolist(), owner[first].tolist(),
                                   (code[first] >> 1).tolist()):
                draws[j].setdefault(li, []).append(px[a:b + 1])
        out = []
        for cm, dj in zip(cms, draws):
            per = {}
            for li, pieces in dj.items():
                lay = cm.layers[li]
                per.setdefault(self.pos[lay.name], []).append((lay.fill, lay.thick, pieces))
            out.append(per)
        return out

    def _fill_points(self, cms: list[ClipMap], c, sn, poses) -> list[np.ndarray]:
        """Per sample, the rows of its polygons' points worth transforming (M_j, 4): a chunk
        of a polygon that lies wholly above the view (or wholly below) keeps only its first
        and last point, which :func:`fill_vertices` allows (its points all have both
        neighbours on that side)."""
        M = [len(cm.fill) for cm in cms]
        if not sum(M):
            return [np.zeros((0, 4)) for _ in cms]
        K = [len(cm.fill_lo) for cm in cms]
        rep = np.repeat(np.arange(len(cms)), K)
        centre = np.concatenate([cm.fill_centre for cm in cms])
        ex = c[rep] * (centre[:, 0] - poses[rep, 0]) + sn[rep] * (centre[:, 1] - poses[rep, 1])  # ego-frame x (m)
        r = np.concatenate([cm.fill_radius for cm in cms]) + 0.5 * self.cfg.resolution_m + 1.0
        (x0, x1), _ = self.view
        off = np.cumsum([0] + M).tolist()  # the samples' points as one array
        lo = np.concatenate([cm.fill_lo + o for cm, o in zip(cms, off)])
        hi = np.concatenate([cm.fill_hi + o for cm, o in zip(cms, off)])
        drop = ((ex - r > x1) | (ex + r < x0)) & (hi - lo >= 2)
        d = np.zeros(off[-1] + 1, np.int32)
        d[lo[drop] + 1] = 1
        d[hi[drop]] = -1
        kept = np.flatnonzero(np.cumsum(d[:-1]) == 0)
        bounds = np.searchsorted(kept, off).tolist()
        return [np.take(cm.fill, kept[bounds[j]:bounds[j + 1]] - off[j], axis=0) for j, cm in enumerate(cms)]

    def __call__(self, lo: int, hi: int) -> None:
        cfg, style, F, sc = self.cfg, self.style, self.F, self.scene
        H, W, Hf, Wf = cfg.height_px, cfg.width_px, cfg.height_px * F, cfg.width_px * F
        ks = self.order[lo:hi]
        s_b, ts, poses = self.scene_idx[ks], self.ts[ks], self.poses[ks]
        n = len(ks)
        # one fine canvas, drawn, filtered and cleared a channel at a time (it stays in cache)
        fine = np.zeros((Hf, Wf), np.uint8)
        half = [np.empty((Hf >> i, Wf >> i), np.uint8) for i in range(1, self.halvings)]
        ids = np.zeros((H, W), np.uint8) if any(c is not None for c in self.vel) else None
        c = np.array([math.cos(p) for p in poses[:, 2].tolist()])
        sn = np.array([math.sin(p) for p in poses[:, 2].tolist()])
        draws = self._map_draws([self.prepared[s] for s in s_b.tolist()], c, sn, poses, Hf, Wf)
        self._add_red_lines(draws, s_b, ts, c, sn, poses)

        # Agents valid at each step and near enough to touch the view, all samples at once.
        ap = sc.agent_pose[s_b, :, ts]  # (n, A, 3)
        near = sc.agent_valid[s_b, :, ts] & (
            np.hypot(ap[..., 0] - poses[:, None, 0], ap[..., 1] - poses[:, None, 1]) < self.radius)
        groups = {self.pos[name]: near & np.isin(sc.agent_kind[s_b], kinds)
                  for name, kinds in (("vehicle", _VEHICLE_KINDS), ("pedestrian_cyclist", _VRU_KINDS))
                  if name in self.pos}
        fine_px = hard_px = code = None
        near_any = near.any(1).tolist()
        if any(near_any):
            size = np.maximum(sc.agent_size[s_b], style.min_agent_size_m)  # (n, A, 2)
            cb, sb = c[:, None, None], sn[:, None, None]
            xb, yb = poses[:, 0, None, None], poses[:, 1, None, None]
            # OpenCV fills every pixel a polygon touches (≈ half a pixel beyond each edge):
            # shrink boxes by half a fine pixel per side so coverage matches the true area.
            shrink = cfg.resolution_m / F
            box = box_corners(ap[..., 0], ap[..., 1], ap[..., 2], size[..., 0] - shrink, size[..., 1] - shrink)
            fine_px = self._to_px(box, cb, sb, xb, yb, F)  # (n, A, 4, 2)
            # fine rows each group's boxes can touch, per sample
            big = np.iinfo(np.int32).max
            rows = {p: ((np.where(g[..., None], fine_px[..., 1], big).min((1, 2)) // ONE - 2).tolist(),
                        (np.where(g[..., None], fine_px[..., 1], -big).max((1, 2)) // ONE + 3).tolist())
                    for p, g in groups.items()}
            if ids is not None:
                hard = box_corners(ap[..., 0], ap[..., 1], ap[..., 2], size[..., 0] - cfg.resolution_m,
                                   size[..., 1] - cfg.resolution_m)  # same half-pixel fill compensation
                hard_px = self._to_px(hard, cb, sb, xb, yb, 1)
                m = near[..., None, None]  # pixels (col, row) each sample's boxes can touch
                box_lo = (np.where(m, hard_px, big).min((1, 2)) // ONE - 2).tolist()
                box_hi = (np.where(m, hard_px, -big).max((1, 2)) // ONE + 3).tolist()
                v = sc.agent_vel[s_b, :, ts]  # (n, A, 2) world -> ego frame
                vel = np.stack([c[:, None] * v[..., 0] + sn[:, None] * v[..., 1],
                                -sn[:, None] * v[..., 0] + c[:, None] * v[..., 1]], -1)
                code = np.clip(np.rint(VEL_ZERO + VEL_SCALE * vel), 0, 255).astype(np.uint8)

        for j in range(n):
            k = int(ks[j])
            out = self.out[k]
            for p, row in enumerate(self.rows):
                r0 = r1 = 0
                for fill, thick, pieces in draws[j].get(p, ()):
                    if fill:
                        cv2.fillPoly(fine, pieces, self.value, cv2.LINE_8, SHIFT)
                    else:
                        cv2.polylines(fine, pieces, False, self.value, thick, cv2.LINE_8, SHIFT)
                    r0, r1 = 0, Hf
                if p in groups and near_any[j]:
                    sel = np.flatnonzero(groups[p][j])
                    if sel.size:
                        cv2.fillPoly(fine, list(fine_px[j, sel]), self.value, cv2.LINE_8, SHIFT)
                        a0, a1 = rows[p][0][j], rows[p][1][j]
                        r0, r1 = (max(min(a0, r0) if r1 > r0 else a0, 0), min(max(a1, r1), Hf))
                if r1 - r0 == Hf:
                    self._filter(fine, half, out[row])
                    fine.fill(0)
                elif r1 > r0:
                    self._filter_rows(fine, half, out[row], r0, r1)
                    fine[r0:r1] = 0
            if ids is not None and near_any[j]:
                idx = np.flatnonzero(near[j])
                self._velocity(k, ids, hard_px[j, idx], code[j, idx], box_lo[j], box_hi[j])
            if self.code_block:  # reduced values -> coverage codes, all occupancy channels in one pass
                blk = out[self.code_block[0]:self.code_block[1]]
                blk = blk.reshape(-1, blk.shape[-1])
                cv2.convertScaleAbs(blk, dst=blk, alpha=self.code_scale)

    def _add_red_lines(self, draws: list[dict], s_b, ts, c, sn, poses) -> None:
        """Add to each sample's draws (as :meth:`_map_draws` gives them) the stop lines of its
        clip's signals that are red at its step and near enough to touch the view, as lines
        of the ``signal_stop`` channel (when it is one of the channels)."""
        sig = self.scene.signals
        if self.sig is None or sig is None or not sig.any:
            return
        K = sig.mask.shape[1]
        xy, head = sig.xy[s_b], sig.heading[s_b]  # (n, K, 2), (n, K)
        red = sig.mask[s_b] & (sig.cls[s_b[:, None], np.arange(K)[None], np.minimum(ts, sig.cls.shape[2] - 1)[:, None]]
                               == STOP)
        red &= np.hypot(xy[..., 0] - poses[:, None, 0], xy[..., 1] - poses[:, None, 1]) < self.radius + 2.0
        half = self.style.signal_half_width_m
        nrm = np.stack([-np.sin(head), np.cos(head)], -1)[:, :, None]  # (n, K, 1, 2)
        ends = xy[:, :, None] + np.array([-half, half])[None, None, :, None] * nrm  # (n, K, 2, 2)
        px = self._to_px(ends, c[:, None, None], sn[:, None, None], poses[:, 0, None, None], poses[:, 1, None, None],
                         self.F)
        thick = self.style.line_width_px * self.F
        for j in range(len(s_b)):
            if red[j].any():
                draws[j].setdefault(self.sig, []).append((False, thick, list(px[j, red[j]])))

    def _filter(self, src: np.ndarray, half: list[np.ndarray], dst: np.ndarray) -> None:
        """Box-filter fine rows ``src`` (F times ``dst``'s rows) into ``dst``."""
        if self.F == 1:
            dst[:] = src
            return
        for buf in half:
            cv2.resize(src, (buf.shape[1], buf.shape[0]), dst=buf, interpolation=cv2.INTER_AREA)
            src = buf
        cv2.resize(src, (dst.shape[1], dst.shape[0]), dst=dst, interpolation=cv2.INTER_AREA)
        if self.halvings and not self.code_block:
            cv2.convertScaleAbs(dst, dst=dst, alpha=self.code_scale)

    def _filter_rows(self, fine: np.ndarray, half: list[np.ndarray], dst: np.ndarray, r0: int, r1: int) -> None:
        """Box-filter fine rows [r0, r1) (widened to whole output rows) into ``dst``."""
        F = self.F
        o0, o1 = r0 // F, -(-r1 // F)
        self._filter(fine[o0 * F:o1 * F], [h[(o0 * F) >> i:(o1 * F) >> i] for i, h in enumerate(half, 1)],
                     dst[o0:o1])

    def _velocity(self, k: int, ids: np.ndarray, px: np.ndarray, code: np.ndarray, lo: list, hi: list) -> None:
        """Velocity codes (n, 2) of agents with hard-edged boxes px (n, 4, 2) inside their
        boxes (later agents on top, as drawing them one by one would); lo, hi: the (col,
        row) pixel range the boxes can touch."""
        H, W = ids.shape
        if hi[0] < 0 or hi[1] < 0 or lo[0] >= W or lo[1] >= H:
            return  # no agent box touches the view
        n = len(px)
        if n > 255:  # more agents than an index image holds: one at a time
            for j in range(n):
                for d, ch in enumerate(self.vel):
                    if ch is not None:
                        cv2.fillPoly(self.out[k, ch], [px[j]], int(code[j, d]), cv2.LINE_8, SHIFT)
            return
        r0, r1 = max(int(lo[1]), 0), min(int(hi[1]), H)  # rows the boxes can touch
        band = ids[r0:r1]
        band[:] = 0
        for j in range(n):
            cv2.fillPoly(ids, [px[j]], j + 1, cv2.LINE_8, SHIFT)
        lut = np.full((2, 256), VEL_ZERO, np.uint8)
        lut[:, 1:n + 1] = code.T
        for d, ch in enumerate(self.vel):
            if ch is not None:
                cv2.LUT(band, lut[d], dst=self.out[k, ch, r0:r1])
