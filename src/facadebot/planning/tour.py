"""From unordered guards to a path the truck can drive (paper, section II.C.1).

1. **Roadmap**: nodes are the guards and the convex corners of every block grown by the
   clearance plus :data:`NODE_MARGIN_M` (reflex corners never lie on a shortest path);
   an edge joins two nodes whose straight segment lies in free space — so never through a
   building's interior, not even between two corners of the same building.
2. **Shortest paths** between guards over the roadmap (Dijkstra, scipy.sparse.csgraph),
   giving the complete guard graph R*.
3. **MST walk**: the minimum spanning tree of R*, walked depth-first from the node whose
   tree is tallest (height in metres of path), visiting at each node the children in order of
   increasing subtree height — detours into concavities come first, the main circuit last.
   The walk's visiting order is then improved by 2-opt on the same R* distances; both
   lengths are reported.
4. **Path**: the shortest roadmap paths between consecutive guards, joined, then smoothed by
   a centripetal Catmull–Rom spline (α = 0.5) through its vertices. Each spline piece is
   checked against free space; a piece that would leave it is replaced by the straight
   segment, which the roadmap guarantees is free.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely
from scipy.sparse.csgraph import minimum_spanning_tree, shortest_path

from facadebot.errors import GiveUpError

from .scene import Scene

FloatArray = npt.NDArray[np.float64]
NODE_MARGIN_M = 0.05
"""Roadmap corners sit this far outside the clearance, so segments between them are free."""
SPLINE_SAMPLES = 8
"""Points per smoothed path segment."""
ALPHA = 0.5


@dataclass(frozen=True)
class Roadmap:
    nodes: FloatArray
    """(m, 2): guards first (``n_guards`` of them), then the corner nodes."""
    n_guards: int
    distance: FloatArray
    """(n_guards, m) shortest-path length from each guard to every node."""
    predecessor: npt.NDArray[np.int32]
    """(n_guards, m) predecessors for path reconstruction (-9999: none)."""
    n_edges: int

    def guard_distances(self) -> FloatArray:
        return np.asarray(self.distance[:, : self.n_guards], dtype=float)

    def path(self, i: int, j: int) -> FloatArray:
        """Polyline (k × 2) of the shortest roadmap path from guard i to guard j."""
        nodes = [j]
        while nodes[-1] != i:
            prev = int(self.predecessor[i, nodes[-1]])
            if prev < 0:
                raise GiveUpError(f"no roadmap path from guard {i} to guard {j}")
            nodes.append(prev)
        return np.asarray(self.nodes[nodes[::-1]], dtype=float)


def corner_nodes(scene: Scene) -> FloatArray:
    """Convex corners of every block grown by clearance + margin, where they are free."""
    grow = scene.clearance_m + NODE_MARGIN_M
    pts = []
    for block in scene.world.blocks:
        if block.distance(scene.world.target.footprint) > scene.d_max_m + grow:
            continue
        grown = block.buffer(grow, join_style="mitre", mitre_limit=2.0)
        for poly in getattr(grown, "geoms", [grown]):
            ring = np.asarray(shapely.geometry.polygon.orient(poly, 1.0).exterior.coords)[:-1]
            prev = np.roll(ring, 1, axis=0)
            nxt = np.roll(ring, -1, axis=0)
            d1, d2 = ring - prev, nxt - ring
            convex = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] > 0
            pts.append(ring[convex])
    if not pts:
        return np.zeros((0, 2))
    allpts = np.concatenate(pts)
    return np.asarray(allpts[scene.in_free_space(allpts)], dtype=float)


def build_roadmap(scene: Scene, guards: FloatArray) -> Roadmap:
    """Visibility roadmap over guards and corners, with shortest paths from every guard."""
    nodes = np.concatenate([np.asarray(guards, float).reshape(-1, 2), corner_nodes(scene)])
    m = len(nodes)
    i, j = np.triu_indices(m, k=1)
    segments = shapely.linestrings(np.stack([nodes[i], nodes[j]], axis=1))
    free = shapely.covers(scene.free, segments)
    i, j = i[free], j[free]
    weight = np.hypot(*(nodes[i] - nodes[j]).T)
    graph = np.zeros((m, m))
    graph[i, j] = weight
    graph[j, i] = weight
    n_guards = len(guards)
    dist, pred = shortest_path(
        graph, method="D", directed=False, indices=np.arange(n_guards), return_predecessors=True
    )
    return Roadmap(nodes, n_guards, np.asarray(dist, float), pred.astype(np.int32), len(i))


# --------------------------------------------------------------------------- ordering


def mst_order(distances: FloatArray) -> list[int]:
    """The MST walk's visiting order over a complete (k × k) distance matrix (see above)."""
    k = len(distances)
    if k <= 2:
        return list(range(k))
    if not np.all(np.isfinite(distances)):
        bad = sorted(set(np.nonzero(~np.isfinite(distances))[0].tolist()))
        raise GiveUpError(f"guards {bad} cannot be reached from the others through free space")
    tree = minimum_spanning_tree(distances).toarray()
    tree = tree + tree.T
    adjacency = [np.nonzero(tree[v])[0].tolist() for v in range(k)]
    return _walk(adjacency, tree, _tallest_root(adjacency, tree))


def _subtree_heights(adjacency: list[list[int]], tree: FloatArray, root: int) -> dict[int, float]:
    """Height (metres, the longest root-to-leaf path) of every subtree when rooted at ``root``."""
    order, parent = [root], {root: -1}
    for v in order:
        for c in adjacency[v]:
            if c != parent[v]:
                parent[c] = v
                order.append(c)
    height: dict[int, float] = {}
    for v in reversed(order):
        kids = [c for c in adjacency[v] if c != parent[v]]
        height[v] = max((tree[v, c] + height[c] for c in kids), default=0.0)
    return height


def _tallest_root(adjacency: list[list[int]], tree: FloatArray) -> int:
    heights = [_subtree_heights(adjacency, tree, r)[r] for r in range(len(adjacency))]
    return int(np.argmax(heights))  # ties: the lowest index


def _walk(adjacency: list[list[int]], tree: FloatArray, root: int) -> list[int]:
    height = _subtree_heights(adjacency, tree, root)
    order: list[int] = []
    stack: list[tuple[int, int]] = [(root, -1)]
    while stack:
        v, parent = stack.pop()
        order.append(v)
        kids = [c for c in adjacency[v] if c != parent]
        kids.sort(key=lambda c: (tree[v, c] + height[c], c))  # shortest subtree first
        stack.extend((c, v) for c in reversed(kids))
    return order


def two_opt(order: list[int], distances: FloatArray) -> list[int]:
    """Improve an open tour by 2-opt segment reversals until no reversal shortens it."""
    best = list(order)
    n = len(best)
    improved = True
    while improved:
        improved = False
        for a in range(n - 2):
            for b in range(a + 2, n):
                i, i1, j = best[a], best[a + 1], best[b]
                j1 = best[b + 1] if b + 1 < n else None
                old = distances[i, i1] + (distances[j, j1] if j1 is not None else 0.0)
                new = distances[i, j] + (distances[i1, j1] if j1 is not None else 0.0)
                if new < old - 1e-9:
                    best[a + 1 : b + 1] = best[a + 1 : b + 1][::-1]
                    improved = True
    return best


def order_length(order: list[int], distances: FloatArray) -> float:
    return float(sum(distances[a, b] for a, b in itertools.pairwise(order)))


# --------------------------------------------------------------------------- the path


def tour_polyline(roadmap: Roadmap, order: list[int]) -> FloatArray:
    """The shortest roadmap paths between consecutive guards of ``order``, joined (k × 2)."""
    if not order:
        return np.zeros((0, 2))
    parts = [roadmap.nodes[[order[0]]]]
    for a, b in itertools.pairwise(order):
        parts.append(roadmap.path(a, b)[1:])
    return np.concatenate(parts)


def smooth_path(
    points: FloatArray, free: object, samples: int = SPLINE_SAMPLES
) -> tuple[FloatArray, int]:
    """Centripetal Catmull–Rom through ``points``; pieces that leave ``free`` stay straight.

    Returns the smoothed polyline and how many pieces fell back to straight segments.
    """
    pts = _dedupe(np.asarray(points, float))
    if len(pts) < 3:
        return pts, 0
    padded = np.vstack([2 * pts[0] - pts[1], pts, 2 * pts[-1] - pts[-2]])
    out = [pts[:1]]
    fallbacks = 0
    for k in range(len(pts) - 1):
        piece = catmull_rom_piece(padded[k : k + 4], samples)
        if shapely.covers(free, shapely.linestrings(piece)):
            out.append(piece[1:])
        else:
            fallbacks += 1
            out.append(pts[k + 1 : k + 2])
    return np.concatenate(out), fallbacks


def catmull_rom_piece(p: FloatArray, samples: int, alpha: float = ALPHA) -> FloatArray:
    """Centripetal Catmull–Rom (Barry–Goldman) from p[1] to p[2], ``samples`` + 1 points."""
    d = np.hypot(*np.diff(p, axis=0).T)
    t = np.concatenate([[0.0], np.cumsum(np.maximum(d, 1e-9) ** alpha)])
    s = np.linspace(t[1], t[2], samples + 1)[:, None]

    def lerp(pa: FloatArray, pb: FloatArray, ta: float, tb: float) -> FloatArray:
        return np.asarray(((tb - s) * pa + (s - ta) * pb) / (tb - ta), dtype=float)

    a1 = lerp(p[0], p[1], t[0], t[1])
    a2 = lerp(p[1], p[2], t[1], t[2])
    a3 = lerp(p[2], p[3], t[2], t[3])
    b1 = ((t[2] - s) * a1 + (s - t[0]) * a2) / (t[2] - t[0])
    b2 = ((t[3] - s) * a2 + (s - t[1]) * a3) / (t[3] - t[1])
    c = ((t[2] - s) * b1 + (s - t[1]) * b2) / (t[2] - t[1])
    c[0], c[-1] = p[1], p[2]
    return np.asarray(c, dtype=float)


def polyline_length(points: FloatArray) -> float:
    return float(np.hypot(*np.diff(points, axis=0).T).sum()) if len(points) > 1 else 0.0


def _dedupe(pts: FloatArray) -> FloatArray:
    if len(pts) < 2:
        return pts
    keep = np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 1e-6])
    return np.asarray(pts[keep], dtype=float)
