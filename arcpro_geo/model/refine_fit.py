"""Continuous refinement: fit a decoded program's heights and vertices to the input points.

Decoded values sit on bin centres (0.01 of the unit cube), so a perfect structural prediction is
still off by up to half a bin; best-of-K cannot beat that floor, gradient descent can. The program
structure (tree, vertex counts) is fixed; the ground height, each layer's height and every contour
vertex move to minimise a two-sided, outlier-robust distance, all in the unit frame:

* points -> surface: exact distance of each point to each wall rectangle (segment x [z0, z1]) and,
  where the point lies over a roof polygon, to that roof plane; the minimum over faces;
* surface -> points: fixed-parameter samples on the exposed walls and roofs (wall (s, t) and roof
  barycentric coordinates drawn once) move with the vertices; distance to the nearest point.

A child's base is its parent's top, so heights chain through the tree. The result is repaired and
checked; the caller keeps it only if its fit (:func:`arcpro_geo.model.surface.fit_error`) improves.
"""
from __future__ import annotations

import mapbox_earcut as earcut
import numpy as np
import shapely
import torch
from shapely.geometry import Polygon

from arcpro_geo.dsl import Layer, Program, ProgramError, check_program, repair_program
from arcpro_geo.dsl.repair import repair_roof

from .surface import _hidden

HUBER_DELTA = 0.02   # unit frame: about two bins; larger residuals count linearly (outliers, clutter)


def _huber(d: torch.Tensor) -> torch.Tensor:
    return torch.where(d < HUBER_DELTA, 0.5 * d * d / HUBER_DELTA, d - 0.5 * HUBER_DELTA)


def _seg_dist(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(P, 2) points, (E, 2) segment ends -> (P, E) distances."""
    d = b - a
    t = ((p[:, None] - a[None]) * d[None]).sum(-1) / (d * d).sum(-1).clamp_min(1e-12)[None]
    c = a[None] + t.clamp(0, 1)[..., None] * d[None]
    return (p[:, None] - c).norm(dim=-1)


class _Fit:
    def __init__(self, program: Program, points: np.ndarray, n_samples: int, seed: int):
        self.p = program
        self.layers = list(program.layers)
        self.index = {l.name: i for i, l in enumerate(self.layers)}
        self.ground = torch.tensor(float(program.ground_z), dtype=torch.float64, requires_grad=True)
        self.h = torch.tensor([l.h for l in self.layers], dtype=torch.float64, requires_grad=True)
        self.v = [torch.tensor(l.contour, dtype=torch.float64, requires_grad=True) for l in self.layers]
        self.pts = torch.as_tensor(points, dtype=torch.float64)
        self._draw_samples(n_samples, np.random.default_rng(seed))

    def params(self):
        return [self.ground, self.h, *self.v]

    def bases(self) -> list[torch.Tensor]:
        base: list[torch.Tensor | None] = [None] * len(self.layers)
        for l in self.p.bfs():
            i = self.index[l.name]
            base[i] = self.ground if l.parent is None else base[self.index[l.parent]] + self.h[self.index[l.parent]]
        return base

    def _draw_samples(self, n: int, rng) -> None:
        """Wall (s, t) and roof barycentric parameters, area-proportional, exposed ones only."""
        area = []
        for l in self.layers:
            c = np.asarray(l.contour)
            edges = np.linalg.norm(np.roll(c, -1, 0) - c, axis=1)
            area.append((edges * l.h, abs(Polygon(c).area)))
        total = sum(e.sum() + r for e, r in area)
        self.walls, self.roofs = [], []
        base = {k: float(v) for k, v in self.p.base_z().items()}
        for i, (l, (edges, roof)) in enumerate(zip(self.layers, area)):
            c = np.asarray(l.contour)
            m = rng.multinomial(max(int(n * edges.sum() / total), 1), edges / edges.sum())
            e = np.repeat(np.arange(len(c)), m)
            s, t = rng.random(len(e)), rng.random(len(e))
            z0 = base[l.name]
            xyz = np.column_stack([c[e] + s[:, None] * (np.roll(c, -1, 0)[e] - c[e]), z0 + t * l.h])
            keep = ~_hidden(self.p, xyz, 1e-6)
            self.walls.append((i, torch.from_numpy(e[keep]), torch.from_numpy(s[keep]), torch.from_numpy(t[keep])))
            idx = np.asarray(earcut.triangulate_float64(c, np.array([len(c)], dtype=np.uint32)), dtype=np.int64).reshape(-1, 3)
            if len(idx) == 0:
                continue
            u, w = c[idx[:, 1]] - c[idx[:, 0]], c[idx[:, 2]] - c[idx[:, 0]]
            ta = 0.5 * np.abs(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0])
            k = rng.choice(len(idx), max(int(n * roof / total), 1), p=ta / ta.sum())
            r1, r2 = rng.random(len(k)), rng.random(len(k))
            flip = r1 + r2 > 1
            r1, r2 = np.where(flip, 1 - r1, r1), np.where(flip, 1 - r2, r2)
            tri_v = c[idx[k]]
            xy = tri_v[:, 0] + r1[:, None] * (tri_v[:, 1] - tri_v[:, 0]) + r2[:, None] * (tri_v[:, 2] - tri_v[:, 0])
            xyz = np.column_stack([xy, np.full(len(xy), z0 + l.h)])
            keep = ~_hidden(self.p, xyz, 1e-6)
            self.roofs.append((i, torch.from_numpy(idx[k][keep]), torch.from_numpy(r1[keep]), torch.from_numpy(r2[keep])))

    def loss(self) -> torch.Tensor:
        base = self.bases()
        face_d = []
        samples = []
        pxy, pz = self.pts[:, :2], self.pts[:, 2]
        for i, l in enumerate(self.layers):
            v = self.v[i]
            z0, z1 = base[i], base[i] + self.h[i]
            a, b = v, torch.roll(v, -1, 0)
            dz = torch.relu(z0 - pz) + torch.relu(pz - z1)
            face_d.append(torch.sqrt(_seg_dist(pxy, a, b) ** 2 + dz[:, None] ** 2 + 1e-12))
            poly = Polygon(v.detach().numpy())
            inside = torch.from_numpy(shapely.contains_xy(poly, pxy[:, 0].numpy(), pxy[:, 1].numpy())) if poly.is_valid else torch.zeros(len(pz), dtype=torch.bool)
            face_d.append(torch.where(inside, (pz - z1).abs(), torch.full_like(pz, 1e3))[:, None])
        for i, e, s, t in self.walls:
            v, z0 = self.v[i], base[i]
            a, b = v[e], torch.roll(v, -1, 0)[e]
            samples.append(torch.cat([a + s[:, None] * (b - a), (z0 + t * self.h[i])[:, None]], 1))
        for i, idx, r1, r2 in self.roofs:
            v = self.v[i]
            t0, t1, t2 = v[idx[:, 0]], v[idx[:, 1]], v[idx[:, 2]]
            xy = t0 + r1[:, None] * (t1 - t0) + r2[:, None] * (t2 - t0)
            samples.append(torch.cat([xy, (base[i] + self.h[i]).expand(len(xy), 1)], 1))
        to_surface = torch.cat(face_d, 1).min(1).values
        loss = _huber(to_surface).mean()
        if samples:
            smp = torch.cat(samples)
            loss = loss + _huber(torch.cdist(smp, self.pts).min(1).values).mean()
        return loss

    def program(self) -> Program:
        layers = []
        for i, l in enumerate(self.layers):
            c = tuple(map(tuple, self.v[i].detach().numpy().tolist()))
            layers.append(Layer(l.name, l.parent, float(self.h[i].detach()), c, repair_roof(l, c)))
        layers = tuple(layers)
        return Program(float(self.ground.detach()), layers)


def refine_program(program: Program, points_unit: np.ndarray, steps: int = 60, lr: float = 2e-3,
                   n_samples: int = 600, seed: int = 0) -> Program | None:
    """The program (unit frame) with heights and vertices fitted to ``points_unit``; None when the
    fitted program cannot be made valid."""
    pts = np.asarray(points_unit, dtype=np.float64)
    if len(pts) > 2000:
        pts = pts[np.random.default_rng(seed).choice(len(pts), 2000, replace=False)]
    fit = _Fit(program, pts, n_samples, seed)
    opt = torch.optim.Adam(fit.params(), lr=lr)
    with torch.enable_grad():
        for _ in range(steps):
            opt.zero_grad()
            fit.loss().backward()
            opt.step()
            with torch.no_grad():
                fit.h.clamp_(min=1e-3)
    try:
        out = repair_program(fit.program())
        check_program(out)
    except ProgramError:
        return None
    if [len(l.contour) for l in out.layers] != [len(l.contour) for l in program.layers]:
        return None   # the repair changed the structure: not a refinement any more
    return out
