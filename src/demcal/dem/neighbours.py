"""Neighbour search: a cell list sized to the domain and Verlet lists with a skin.

Cells (edge 2 r_max + skin) wrap around like ``warp.HashGrid`` so the table stays near 4 cells
per sphere however tall the domain; sphere indices are radix-sorted by cell and each pair
search visits the 27 surrounding cells in one tight loop (measured ~10% faster than
``hash_grid_query`` for a whole rebuild on the CPU; it also needs no CUDA-specific grid).

The lists hold every sphere pair (and sphere-triangle pair) closer than the contact distance
plus ``skin``: a half list (each pair once, found from the cell of one of the two spheres
through the 13 cells ahead of it and its own: half the search of 27 cells) for the scatter
contact kernel, or a full list (each pair in both rows) for the gather kernel. Row ``r`` belongs to sphere
``order[r]``: the identity, or the cell order of the last build (a launch in cell order puts
neighbouring spheres on neighbouring threads). Slot ``k`` of row ``r`` is at ``r * row_stride +
k * slot_stride``: per sphere (``row_stride = max_nbr``, the CPU default: one sphere's partners
are contiguous) or per slot (``slot_stride = capacity``, the CUDA default: a warp's threads read
consecutive words). They are rebuilt only when some sphere has moved more than ``skin / 2`` since
the last build (or a wall has moved so far that ``sphere + wall`` motion may exceed the skin).
Contact history (tangential displacement, rolling spring) is carried across a rebuild, keyed
by the partner's sphere index or the triangle index. Memory is O(N * max neighbours); a build
is O(N) (cell list, radix sort) plus O(N log F) for the wall BVH queries.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from demcal.dem.launch import replay
from demcal.dem.walls import triangle_closest_feature

# forward kernels only: no adjoint code to compile
wp.set_module_options({"enable_backward": False})


@wp.func
def wrapped_cell(p: wp.vec3, lower: wp.vec3, inv_cell: wp.float32, nx: int, ny: int, nz: int) -> int:
    # cell of p in a grid that wraps around (like warp.HashGrid): far cells share a bucket,
    # neighbour cells never do while every dimension is >= 3
    cx = int(wp.floor((p[0] - lower[0]) * inv_cell))
    cy = int(wp.floor((p[1] - lower[1]) * inv_cell))
    cz = int(wp.floor((p[2] - lower[2]) * inv_cell))
    return wrapped_index(cx, cy, cz, nx, ny, nz)


@wp.func
def wrap_coordinate(c: int, n: int) -> int:
    w = c % n
    if w < 0:
        w += n
    return w


@wp.func
def wrapped_index(cx: int, cy: int, cz: int, nx: int, ny: int, nz: int) -> int:
    x = cx % nx
    y = cy % ny
    z = cz % nz
    if x < 0:
        x += nx
    if y < 0:
        y += ny
    if z < 0:
        z += nz
    return (z * ny + y) * nx + x


@wp.kernel(enable_backward=False)
def assign_cells(position: wp.array(dtype=wp.vec3), active: wp.array(dtype=wp.int32), lower: wp.vec3,
                 inv_cell: wp.float32, nx: int, ny: int, nz: int, keys: wp.array(dtype=wp.int32),
                 values: wp.array(dtype=wp.int32)):
    i = wp.tid()
    if active[i] == 0:
        keys[i] = nx * ny * nz    # sorts after every real cell
    else:
        keys[i] = wrapped_cell(position[i], lower, inv_cell, nx, ny, nz)
    values[i] = i


@wp.kernel(enable_backward=False)
def cell_bounds(keys: wp.array(dtype=wp.int32), n: int, n_cells: int, cell_start: wp.array(dtype=wp.int32),
                cell_end: wp.array(dtype=wp.int32)):
    s = wp.tid()
    k = keys[s]
    if k >= n_cells:
        return
    if s == 0 or keys[s - 1] != k:
        cell_start[k] = s
    if s == n - 1 or keys[s + 1] != k:
        cell_end[k] = s + 1


@wp.func
def previous_row(i: int, ordered: int, old_rank: wp.array(dtype=wp.int32), old_n: int,
                 old_count: wp.array(dtype=wp.int32), row_stride: int):
    # (start, length) of sphere i's row in the last build (length 0 if it was inserted since)
    old_row = i
    if ordered != 0:
        old_row = old_rank[i]
    n_old = int(0)
    if i < old_n:
        n_old = old_count[old_row]
    return old_row * row_stride, n_old


@wp.kernel(enable_backward=False)
def build_pair_list(
    cell_start: wp.array(dtype=wp.int32), cell_end: wp.array(dtype=wp.int32), sorted_index: wp.array(dtype=wp.int32),
    lower: wp.vec3, inv_cell: wp.float32, nx: int, ny: int, nz: int, position: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=wp.float32),
    active: wp.array(dtype=wp.int32), body: wp.array(dtype=wp.int32), same_body_contacts: int,
    max_radius: wp.float32, skin: wp.float32, max_nbr: int, full: int, ordered: int,
    new_order: wp.array(dtype=wp.int32), old_rank: wp.array(dtype=wp.int32), old_n: int, row_stride: int,
    slot_stride: int,
    old_count: wp.array(dtype=wp.int32), old_j: wp.array(dtype=wp.int32), old_shear: wp.array(dtype=wp.vec3),
    old_roll: wp.array(dtype=wp.vec3), carry_roll: int,
    new_count: wp.array(dtype=wp.int32), new_j: wp.array(dtype=wp.int32), new_shear: wp.array(dtype=wp.vec3),
    new_roll: wp.array(dtype=wp.vec3), overflow: wp.array(dtype=wp.int32),
):
    row = wp.tid()
    i = row
    if ordered != 0:
        i = new_order[row]
    if active[i] == 0:
        new_count[row] = 0
        return
    p = position[i]
    ri = radius[i]
    bi = body[i]
    base = row * row_stride
    c = int(0)
    old_base, n_old = previous_row(i, ordered, old_rank, old_n, old_count, row_stride)
    cx = int(wp.floor((p[0] - lower[0]) * inv_cell))
    cy = int(wp.floor((p[1] - lower[1]) * inv_cell))
    cz = int(wp.floor((p[2] - lower[2]) * inv_cell))
    # wrapped coordinates of the first of the 3 x 3 x 3 cells, then step with a cheap wrap
    # (no integer modulo inside the loop)
    x0 = wrap_coordinate(cx - 1, nx)
    y = wrap_coordinate(cy - 1, ny)
    z = wrap_coordinate(cz - 1, nz)
    for dz in range(3):
        yy = y
        for dy in range(3):
            x = x0
            crow = (z * ny + yy) * nx
            for dx in range(3):
                cell = crow + x
                x += 1
                if x == nx:
                    x = 0
                # full list: all 27 cells; half list: the own cell (partners j > i) and the 13 cells
                # ahead of it (all partners), so each pair is found from one side only
                ahead = dz > 1 or (dz == 1 and (dy > 1 or (dy == 1 and dx > 1)))
                own = dz == 1 and dy == 1 and dx == 1
                if full != 0 or ahead or own:
                    for sidx in range(cell_start[cell], cell_end[cell]):
                        j = sorted_index[sidx]
                        if j == i or (full == 0 and own and j < i):
                            continue
                        if same_body_contacts == 0 and bi >= 0 and body[j] == bi:
                            continue
                        cut = ri + radius[j] + skin
                        if wp.length_sq(p - position[j]) < cut * cut:
                            if c < max_nbr:
                                slot = base + c * slot_stride
                                new_j[slot] = j
                                s = wp.vec3(0.0)
                                m = wp.vec3(0.0)
                                # carry contact history keyed by the partner index: from this row, or
                                # (half list) from the partner's row, seen from the other side
                                found = int(0)
                                for k in range(n_old):
                                    if found == 0 and old_j[old_base + k * slot_stride] == j:
                                        s = old_shear[old_base + k * slot_stride]
                                        if carry_roll != 0:
                                            m = old_roll[old_base + k * slot_stride]
                                        found = 1
                                if found == 0 and full == 0:
                                    jbase, n_old_j = previous_row(j, ordered, old_rank, old_n, old_count, row_stride)
                                    for k in range(n_old_j):
                                        if found == 0 and old_j[jbase + k * slot_stride] == i:
                                            s = -old_shear[jbase + k * slot_stride]
                                            if carry_roll != 0:
                                                m = -old_roll[jbase + k * slot_stride]
                                            found = 1
                                new_shear[slot] = s
                                if carry_roll != 0:
                                    new_roll[slot] = m
                            c += 1
            yy += 1
            if yy == ny:
                yy = 0
        z += 1
        if z == nz:
            z = 0
    if c > max_nbr:
        wp.atomic_max(overflow, 0, c)
        c = max_nbr
    new_count[row] = c


@wp.kernel(enable_backward=False)
def build_wall_list(
    position: wp.array(dtype=wp.vec3), radius: wp.array(dtype=wp.float32), active: wp.array(dtype=wp.int32),
    mesh_ids: wp.array(dtype=wp.uint64), face_offset: wp.array(dtype=wp.int32), n_walls: int,
    wall_offset: wp.array(dtype=wp.vec3), verts: wp.array(dtype=wp.vec3), faces: wp.array(dtype=wp.int32),
    skin: wp.float32, max_wall: int, ordered: int, new_order: wp.array(dtype=wp.int32),
    old_rank: wp.array(dtype=wp.int32), old_n: int, row_stride: int, slot_stride: int,
    old_count: wp.array(dtype=wp.int32), old_tri: wp.array(dtype=wp.int32), old_shear: wp.array(dtype=wp.vec3),
    old_roll: wp.array(dtype=wp.vec3), old_flag: wp.array(dtype=wp.int32),
    new_count: wp.array(dtype=wp.int32), new_tri: wp.array(dtype=wp.int32), new_shear: wp.array(dtype=wp.vec3),
    new_roll: wp.array(dtype=wp.vec3), new_flag: wp.array(dtype=wp.int32), overflow: wp.array(dtype=wp.int32),
):
    row = wp.tid()
    i = row
    if ordered != 0:
        i = new_order[row]
    if active[i] == 0:
        new_count[row] = 0
        return
    reach = radius[i] + skin
    base = row * row_stride
    old_base, n_old = previous_row(i, ordered, old_rank, old_n, old_count, row_stride)
    c = int(0)
    for w in range(n_walls):
        p = position[i] - wall_offset[w]
        lo = p - wp.vec3(reach, reach, reach)
        hi = p + wp.vec3(reach, reach, reach)
        query = wp.mesh_query_aabb(mesh_ids[w], lo, hi)
        local = int(0)
        while wp.mesh_query_aabb_next(query, local):
            t = face_offset[w] + local
            q = triangle_closest_feature(p, verts[faces[3 * t]], verts[faces[3 * t + 1]], verts[faces[3 * t + 2]])
            if wp.length_sq(p - wp.vec3(q[0], q[1], q[2])) < reach * reach:
                if c < max_wall:
                    slot = base + c * slot_stride
                    new_tri[slot] = t
                    s = wp.vec3(0.0)
                    m = wp.vec3(0.0)
                    f = int(0)
                    # carry contact history keyed by the triangle index
                    for k in range(n_old):
                        if old_tri[old_base + k * slot_stride] == t:
                            s = old_shear[old_base + k * slot_stride]
                            m = old_roll[old_base + k * slot_stride]
                            f = old_flag[old_base + k * slot_stride]
                            break
                    new_shear[slot] = s
                    new_roll[slot] = m
                    new_flag[slot] = f
                c += 1
    if c > max_wall:
        wp.atomic_max(overflow, 1, c)
        c = max_wall
    new_count[row] = c


@wp.kernel(enable_backward=False)
def copy_order(values: wp.array(dtype=wp.int32), order: wp.array(dtype=wp.int32)):
    r = wp.tid()
    order[r] = values[r]


@wp.kernel(enable_backward=False)
def invert_order(order: wp.array(dtype=wp.int32), rank: wp.array(dtype=wp.int32)):
    r = wp.tid()
    rank[order[r]] = r


class NeighbourLists:
    """Double-buffered Verlet pair list and wall-candidate list with their contact history.

    full: both rows hold a pair (gather); per_slot: the per-slot layout; ordered: rows in the cell
    order of each build (``order[cur]`` maps rows to spheres, ``rank[cur]`` spheres to rows).
    """

    def __init__(self, device, capacity: int, max_nbr: int, max_wall: int, type_c: bool, full: bool = False,
                 per_slot: bool = False, ordered: bool = False):
        self.device = device
        self.capacity = capacity
        self.type_c = type_c
        self.full = bool(full)
        self.per_slot = bool(per_slot)
        self.ordered = bool(ordered)
        self.max_nbr = max_nbr
        self.max_wall = max_wall
        self.pairs = [self._pair_buffers(max_nbr) for _ in range(2)]
        self.walls = [self._wall_buffers(max_wall) for _ in range(2)]
        identity = np.arange(capacity, dtype=np.int32)
        self.orders = [wp.array(identity, dtype=wp.int32, device=device) for _ in range(2)]
        self.ranks = [wp.array(identity, dtype=wp.int32, device=device) for _ in range(2)]
        self.cur = 0
        self.n_built = 0  # spheres (slots) the current build covered
        self.overflow = wp.zeros(2, dtype=wp.int32, device=device)
        self.grid_dims = None
        self.keys = wp.zeros(2 * capacity, dtype=wp.int32, device=device)      # radix sort needs 2n
        self.values = wp.zeros(2 * capacity, dtype=wp.int32, device=device)
        self.builds = 0
        self._build_cache: dict = {}
        self._grids: dict = {}

    def strides(self, k: int) -> tuple[int, int]:
        """(row stride, slot stride) of a list with k slots per row."""
        return (1, self.capacity) if self.per_slot else (k, 1)

    def _pair_buffers(self, k: int) -> dict:
        d, n = self.device, self.capacity
        return {"count": wp.zeros(n, dtype=wp.int32, device=d),
                "j": wp.zeros(n * k, dtype=wp.int32, device=d),
                "shear": wp.zeros(n * k, dtype=wp.vec3, device=d),
                "roll": wp.zeros(n * k if self.type_c else 1, dtype=wp.vec3, device=d)}

    def _wall_buffers(self, k: int) -> dict:
        d, n = self.device, self.capacity
        return {"count": wp.zeros(n, dtype=wp.int32, device=d),
                "tri": wp.zeros(n * k, dtype=wp.int32, device=d),
                "shear": wp.zeros(n * k, dtype=wp.vec3, device=d),
                "roll": wp.zeros(n * k, dtype=wp.vec3, device=d),
                "flag": wp.zeros(n * k, dtype=wp.int32, device=d),
                # the closest point of each candidate this step (contact kernel scratch, pass 1 -> 2)
                "closest": wp.zeros(n * k, dtype=wp.vec4, device=d)}

    @property
    def pair(self) -> dict:
        return self.pairs[self.cur]

    @property
    def wall(self) -> dict:
        return self.walls[self.cur]

    @property
    def order(self):
        """Row -> sphere of the current build."""
        return self.orders[self.cur]

    def rows(self, values: np.ndarray, k: int) -> np.ndarray:
        """A list array (capacity * k entries, any trailing shape) as (capacity rows, k slots, ...)."""
        tail = values.shape[1:]
        if self.per_slot:
            return np.swapaxes(values.reshape((k, self.capacity) + tail), 0, 1)
        return values.reshape((self.capacity, k) + tail)

    def _flat(self, rows: np.ndarray) -> np.ndarray:
        if self.per_slot:
            rows = np.swapaxes(rows, 0, 1)
        return np.ascontiguousarray(rows).reshape((-1,) + rows.shape[2:])

    def pairs_of_rows(self, n_used: int) -> tuple[np.ndarray, np.ndarray]:
        """(i, j) sphere indices of every listed pair of the current build (numpy, for read-outs)."""
        cnt = self.pair["count"].numpy()
        js = self.rows(self.pair["j"].numpy(), self.max_nbr)
        mask = np.arange(self.max_nbr)[None, :] < cnt[:, None]
        owner = self.order.numpy() if self.ordered else np.arange(self.capacity)
        ii = np.repeat(owner[:, None], self.max_nbr, axis=1)[mask]
        keep = ii < n_used
        return ii[keep], js[mask][keep]

    def _cells(self, lower: np.ndarray, upper: np.ndarray, cell: float, n_used: int) -> tuple[int, int, int]:
        """Dimensions of the wrapped cell grid: the domain in cells, shrunk to ~4 cells per sphere."""
        ext = np.maximum(upper - lower, cell)
        dims = np.maximum(3, np.ceil(ext / cell)).astype(np.int64)
        # every build clears every cell: keep the table near the number of spheres
        limit = max(4096, 4 * n_used)
        while int(np.prod(dims)) > limit and np.any(dims > 3):
            dims = np.maximum(3, (dims * 0.8).astype(np.int64))
        dims = tuple(int(x) for x in dims)
        if self.grid_dims != dims:
            # one table per grid (a measured skin may switch between two cell sizes)
            if dims not in self._grids:
                n_cells = int(np.prod(dims))
                self._grids[dims] = (wp.zeros(n_cells, dtype=wp.int32, device=self.device),
                                     wp.zeros(n_cells, dtype=wp.int32, device=self.device))
            self.cell_start, self.cell_end = self._grids[dims]
            self.grid_dims = dims
        return dims

    def _grow(self, which: str, needed: int) -> None:
        """Enlarge one list (history of the current build is rebuilt from the old one next)."""
        k = int(math.ceil(needed * 1.25)) + 2
        if which == "pair":
            old, k_old, names = self.pairs[self.cur], self.max_nbr, ("j", "shear") + (("roll",) if self.type_c else ())
            self.max_nbr = k
            fresh = [self._pair_buffers(k) for _ in range(2)]
        else:
            old, k_old, names = self.walls[self.cur], self.max_wall, ("tri", "shear", "roll", "flag")
            self.max_wall = k
            fresh = [self._wall_buffers(k) for _ in range(2)]
        # re-layout the current list into the new stride so history survives
        for name in names:
            src = self.rows(old[name].numpy(), k_old)
            dst = np.zeros((self.capacity, k) + src.shape[2:], dtype=src.dtype)
            dst[:, :k_old] = src
            fresh[self.cur][name].assign(self._flat(dst))
        fresh[self.cur]["count"].assign(old["count"].numpy())
        if which == "pair":
            self.pairs = fresh
        else:
            self.walls = fresh
        self._build_cache = {}

    def _record_build(self, model, state, n_used: int, skin: float, max_radius: float, same_body_contacts: bool,
                      wall_offset, dims) -> tuple[list, list]:
        """The build's launches (before and after the radix sort) with their arguments packed."""
        nx, ny, nz = dims
        lower = wp.vec3(*np.asarray(model.domain[0], dtype=np.float32))
        inv_cell = float(1.0 / (2.0 * max_radius + skin))
        new = 1 - self.cur
        rec = dict(device=self.device, record_cmd=True)
        before = [wp.launch(assign_cells, dim=n_used, inputs=[
            state.position, state.active, lower, inv_cell, nx, ny, nz, self.keys, self.values], **rec)]
        after = [wp.launch(cell_bounds, dim=n_used, inputs=[
            self.keys, n_used, nx * ny * nz, self.cell_start, self.cell_end], **rec)]
        ordered = int(self.ordered)
        if self.ordered:
            after.append(wp.launch(copy_order, dim=n_used, inputs=[self.values, self.orders[new]], **rec))
            after.append(wp.launch(invert_order, dim=n_used, inputs=[self.orders[new], self.ranks[new]], **rec))
        rs, ss = self.strides(self.max_nbr)
        old_p, new_p = self.pairs[self.cur], self.pairs[new]
        after.append(wp.launch(build_pair_list, dim=n_used, inputs=[
            self.cell_start, self.cell_end, self.values, lower, inv_cell, nx, ny, nz, state.position,
            model.radius, state.active, model.body, int(same_body_contacts),
            float(max_radius), float(skin), self.max_nbr, int(self.full), ordered, self.orders[new],
            self.ranks[self.cur], self.n_built, rs, ss,
            old_p["count"], old_p["j"], old_p["shear"], old_p["roll"], int(self.type_c),
            new_p["count"], new_p["j"], new_p["shear"], new_p["roll"], self.overflow], **rec))
        if model.n_walls:
            old_w, new_w = self.walls[self.cur], self.walls[new]
            rs, ss = self.strides(self.max_wall)
            after.append(wp.launch(build_wall_list, dim=n_used, inputs=[
                state.position, model.radius, state.active, model.wall_mesh_ids, model.wall_face_offset,
                model.n_walls, wall_offset, model.wall_vertices, model.wall_faces, float(skin), self.max_wall,
                ordered, self.orders[new], self.ranks[self.cur], self.n_built, rs, ss,
                old_w["count"], old_w["tri"], old_w["shear"], old_w["roll"], old_w["flag"],
                new_w["count"], new_w["tri"], new_w["shear"], new_w["roll"], new_w["flag"], self.overflow], **rec))
        return replay(before), replay(after)

    def rebuild(self, model, state, n_used: int, skin: float, max_radius: float, same_body_contacts: bool,
                wall_offset) -> None:
        """Rebuild both lists from the current positions, carrying contact history over."""
        if n_used == 0:
            return
        cell = 2.0 * max_radius + skin
        while True:
            dims = self._cells(np.asarray(model.domain[0]), np.asarray(model.domain[1]), cell, n_used)
            # the launches of a build, recorded once per buffer, size and grid (builds are frequent)
            key = (self.cur, dims, n_used, self.n_built, self.max_nbr, self.max_wall, skin, max_radius,
                   bool(same_body_contacts), id(wall_offset))
            launches = self._build_cache.get(key)
            if launches is None:
                if len(self._build_cache) > 16:
                    self._build_cache.clear()
                launches = self._build_cache[key] = self._record_build(
                    model, state, n_used, skin, max_radius, same_body_contacts, wall_offset, dims)
            before, after = launches
            # cell list: sort sphere indices by cell, then each cell's range in the sorted order
            for cmd in before:
                cmd.launch()
            wp.utils.radix_sort_pairs(self.keys, self.values, n_used)
            self.cell_start.zero_()
            self.cell_end.zero_()
            self.overflow.zero_()
            for cmd in after:
                cmd.launch()
            ov = self.overflow.numpy()
            if ov[0] > self.max_nbr:
                self._grow("pair", int(ov[0]))
                continue
            if ov[1] > self.max_wall:
                self._grow("wall", int(ov[1]))
                continue
            break
        self.cur = 1 - self.cur
        self.n_built = n_used
        self.builds += 1
