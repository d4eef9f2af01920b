"""The solver's frame loop as fused CPU kernels (Numba): the default on the CPU.

Why: torch runs one pass over memory per operation, so a substep of a few
dozen small operations on [3, V, B] arrays is memory-bound (docs/decisions.md).
Here one call advances a whole frame. Trials go a block of LANES at a time: a
block's state (about 100 kB) is copied into local arrays that stay in cache
for all of the frame's substeps, and every expression runs across the block's
trials in SIMD registers.

The arithmetic is the torch solver's, step for step (`Solver._predict_eager`,
`Contacts`, `damp_deformation`); the two agree to float rounding, which
tests check. Lanes never mix: a trial's result does not depend on the other
trials of its block or batch, bit for bit.

Contacts with capsules are few and differ from trial to trial, so they are
not run across the block's lanes: the candidates are (edge, trial) and
(vertex, trial) pairs. (Across lanes, every candidate of any trial in a
block would be computed in all of the block's lanes: several times the
candidates of its trials taken one by one.) Edge contacts, the costliest,
are packed: a chunk of pairs is copied into contiguous arrays, computed
across pairs in SIMD, and its terms added back to the vertices one by one.

How the code is shaped for LLVM's vectoriser (each rule is measured: a loop
that breaks one runs 5-10x slower):
- a block array holds one row per vertex: positions are [V, 4 * LANES] with
  x, y, z and the inverse mass at offsets X, Y, Z and W. What a lane loop
  reads then sits in few rows at constant offsets, and LLVM needs few
  run-time aliasing checks (past 8 it gives up and the loop stays scalar);
- lane loops are innermost, and their conditionals pick between values
  (selects), never between stores, and are not nested;
- no reductions over lanes inside a lane loop: a float min or max reduction
  vectorises only under "nnan", which would hide a diverged trial's NaN;
- error_model="numpy": a float division by zero gives inf, as in torch. The
  default raises a Python exception, and its test on every division stops
  vectorisation;
- every float is float32; a Python float literal would promote the
  arithmetic to float64, at half the SIMD width, so constants are float32
  module globals;
- where even that leaves LLVM guarding a loop with aliasing checks that
  cost more than its arithmetic, the loop is written as LLVM vector code
  (`_Lanes`): the distance constraints, whose two rows LLVM cannot prove
  apart.

The settle's first-contact sweep (`first_contact_lifts`) lives here too:
torch's version spends most of its time in temporaries.

Why one file: Numba's on-disk cache (`cache=True`) checks only the source
file of the kernel it compiled, and freezes the module globals a kernel
reads. A kernel in another file that called a helper, or
read a constant, from this one would keep a stale compiled copy after an
edit here. The frame loop, the constraint pass, the contacts and the
first-contact sweep call each other's helpers (`_capsule_sd`, `_box_sd`,
`_Lanes`) and share the constants, so they stay together. A kernel that
shares nothing lives in its own file: the camera's z-buffer is
sim/raster.py. The host side, which packs the kernels' arguments and is
never compiled (`FusedSolver` and the records it hands them), is
sim/fused.py.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, overload

# Trials per block. A lane loop's run-time aliasing checks are shared by the
# block's trials, so wide blocks pay where a loop has them; with the distance
# constraints written as vector code (`_Lanes`), 16 and 32 run a drop frame
# within noise of each other, and 8 runs 1.6-1.9x slower.
LANES = 32
X, Y, Z, W = 0, LANES, 2 * LANES, 3 * LANES  # offsets in a vertex's row

F32 = np.float32
ZERO, ONE, HALF = F32(0.0), F32(1.0), F32(0.5)
TINY, SMALL = F32(1e-12), F32(1e-9)
INF = F32(np.inf)
TWO, QUARTER, FAR = F32(2.0), F32(0.25), F32(1e6)
PACK = 256  # edge-capsule pairs computed together; a constant, so rows sit at fixed offsets
# Contact search: 1.5x the farthest a vertex can move, plus 0.1 mm (Contacts.find).
MARGIN, SLACK = F32(1.5), F32(1e-4)
# Planes and boxes get 1 cm more. The search bounds a vertex's travel by its
# velocity, but a constraint or contact correction can move it further within
# a substep; torch tests planes densely, so a miss here would differ from it.
# (Garments lying crumpled on the floor miss contacts at the bare margin.)
GROUND_SLACK = F32(0.01)
# No fastmath, on purpose: with it, a kernel's rounding depends on where LLVM
# compiled it. Numba links each callee's optimised IR into its callers and
# optimises again; a callee compiled afresh and one loaded from the cache
# reach a caller in different forms, so a reassociated sum or a fused
# multiply-add came out differently, and a first (cold) run of a new install
# disagreed with every later (cached) one in every trial. Strict IEEE
# arithmetic rounds the same in any context (tests run a cold compile). The
# lane loops still vectorise; a paper trial costs 10-15 % more
# (docs/performance.md), a price for datasets that can be made again.
jit = numba.njit(error_model="numpy", cache=True, nogil=True)


# --- explicit SIMD: a row's lanes as one LLVM vector ------------------------------------
# Here, not in a module of their own: Numba's on-disk cache checks only the
# file of the kernel it compiled, so an edit to a helper elsewhere would leave
# stale kernels in the cache.

W_ROW = 3  # the inverse mass's place in a loaded row: [x, y, z, w]


class _Vec:
    """LANES float32 values as one LLVM vector, in an intrinsic's code generator.

    Its operators emit vector instructions, so a generator reads like the lane
    loop it replaces.
    """

    def __init__(self, builder, value):
        self.builder, self.value = builder, value

    def _op(self, name, other):
        emit = getattr(self.builder, name)
        return _Vec(self.builder, emit(self.value, other.value))

    def __add__(self, other):
        return self._op("fadd", other)

    def __sub__(self, other):
        return self._op("fsub", other)

    def __mul__(self, other):
        return self._op("fmul", other)

    def __truediv__(self, other):
        return self._op("fdiv", other)


class _Lanes:
    """Vector operations on a flattened block array [V * 4 * LANES], for an intrinsic."""

    TYPE = ir.VectorType(ir.FloatType(), LANES)

    def __init__(self, context, builder, array_type, array):
        self.context, self.builder = context, builder
        self.data = context.make_array(array_type)(context, builder, array).data

    @staticmethod
    def rows(context, builder, sig, args):
        """(lanes, row of vertex i, row of vertex j, *scalars) of an intrinsic (flat, i, j, ...)."""
        lanes = _Lanes(context, builder, sig.args[0], args[0])
        return (lanes, _Row(lanes, args[1]), _Row(lanes, args[2]), *args[3:])

    def splat(self, scalar) -> _Vec:
        """A float32 (an LLVM value or a numpy constant) in every lane."""
        if not isinstance(scalar, ir.Value):
            scalar = ir.Constant(ir.FloatType(), float(scalar))
        one = self.builder.insert_element(ir.Constant(self.TYPE, ir.Undefined), scalar, _I32_0)
        return _Vec(self.builder, self.builder.shuffle_vector(one, one, _SPLAT))

    def per_constraint(self, array_type, array, k) -> _Vec:
        """Constraint k's value in every lane: element k of a shared array [C],
        splat, or row k of a per-lane array [C, LANES]."""
        b = self.builder
        data = self.context.make_array(array_type)(self.context, b, array).data
        if array_type.ndim == 1:
            return self.splat(b.load(b.gep(data, [k], inbounds=True)))
        start = b.mul(k, ir.Constant(k.type, LANES))
        row = b.bitcast(b.gep(data, [start], inbounds=True), self.TYPE.as_pointer())
        return _Vec(b, b.load(row, align=4))

    def sqrt(self, v: _Vec) -> _Vec:
        fn = self._intrinsic("llvm.sqrt", 1)
        return _Vec(self.builder, self.builder.call(fn, [v.value]))

    def max(self, a: _Vec, b) -> _Vec:
        """Numba's max(a, b), lane by lane: b if b > a else a (so a NaN in a stays)."""
        b = b if isinstance(b, _Vec) else self.splat(b)
        greater = self.builder.fcmp_ordered(">", b.value, a.value)
        return _Vec(self.builder, self.builder.select(greater, b.value, a.value))

    def _intrinsic(self, name, n_args):
        fnty = ir.FunctionType(self.TYPE, [self.TYPE] * n_args)
        return cgutils.get_or_insert_function(self.builder.module, fnty, f"{name}.v{LANES}f32")


class _Row:
    """A vertex's row of a block array: x, y, z and w, each across the lanes."""

    def __init__(self, lanes: _Lanes, vertex):
        self.lanes = lanes
        b = lanes.builder
        start = b.mul(vertex, ir.Constant(vertex.type, 4 * LANES))
        offsets = [b.add(start, ir.Constant(vertex.type, c * LANES)) for c in range(4)]
        self.pointers = [
            b.bitcast(b.gep(lanes.data, [o], inbounds=True), _Lanes.TYPE.as_pointer())
            for o in offsets
        ]

    def load(self) -> list[_Vec]:
        b = self.lanes.builder
        return [_Vec(b, b.load(p, align=4)) for p in self.pointers]

    def store(self, values: list[_Vec]) -> None:
        """Stores x, y and z (or as many as given) from `values`."""
        for p, v in zip(self.pointers, values):
            self.lanes.builder.store(v.value, p, align=4)


_I32_0 = ir.Constant(ir.IntType(32), 0)
_SPLAT = ir.Constant(ir.VectorType(ir.IntType(32), LANES), [0] * LANES)


# --- one frame ----------------------------------------------------------------------


@jit
def step_frame(
    x, v, w, contact, mass, constraints, edges, scene, held, substeps, dt, refresh, damping,
    block, self_contact,
):  # fmt: skip
    """Advance x, v [3, V, B] (float32, in place) by `substeps` substeps of dt.

    w [V, B] are the inverse masses (0 where held), mass the masses, shared [V]
    or each trial's own [V, B], and contact the friction coefficient and
    contact thickness (m) against the scene and half the garment's longest
    edge (m): three shared scalars, or each trial's own [3, B]. The constraints'
    rest lengths and alphas are shared [C] or each trial's own [C, B].

    Contact candidates are found every `refresh` substeps; at the end, the
    fraction `damping` of each trial's deformation velocity is removed.
    With `self_contact.on`, the garment's vertices also keep their distance
    from its other triangles.
    """
    batch = x.shape[2]
    horizon = F32(refresh) * dt
    # Self-contacts are searched less often: the search costs more than the
    # capsules', and layers move little relative to each other.
    self_refresh = SELF_REFRESH * refresh
    self_horizon = F32(self_refresh) * dt
    for b0 in range(0, batch, LANES):
        lanes = _lanes(b0, batch)
        _load_block(x, v, w, held, lanes, block)
        block_constraints = _constraints_of_block(constraints, lanes, block)
        masses = _masses_of_block(mass, lanes, block)
        surface = _surface_of_block(contact, lanes, block)
        for k in range(substeps):
            if k % refresh == 0 or _outran(block):
                find_contacts(block, edges, scene, horizon, surface)
            if self_contact.on and k % self_refresh == 0:
                find_self_contacts(block, self_contact, self_horizon)
            substep(block, masses, block_constraints, edges, scene, surface, held.on,
                    held.keep, dt, self_contact, self_horizon)  # fmt: skip
            if self_contact.on:
                track_self_travel(block, self_contact, dt)
        if damping > ZERO:
            damp_deformation(block, masses, damping)
        _store_block(x, v, held, lanes, block)


@jit
def _lanes(b0, batch):
    """Batch column of each lane of the block starting at b0; -1 pads the last block.

    A padding lane simulates a copy of the block's first trial and is not stored.
    """
    lanes = np.empty(LANES, np.int64)
    for lane in range(LANES):
        lanes[lane] = b0 + lane if b0 + lane < batch else -1
    return lanes


def _constraints_of_block(constraints, lanes, block):
    """The constraints as a block's lanes see them: shared rest lengths and alphas
    [C] as they are, or each trial's own [C, B] gathered into block.rest and
    block.alpha [C, L]."""


@overload(_constraints_of_block)
def _constraints_of_block_impl(constraints, lanes, block):
    if constraints.types[3].ndim == 1:  # then the rest lengths are shared too
        return lambda constraints, lanes, block: constraints

    def gather(constraints, lanes, block):
        rest, alpha = constraints[2], constraints[3]
        for lane in range(LANES):
            b = lanes[lane] if lanes[lane] >= 0 else lanes[0]
            for k in range(alpha.shape[0]):
                block.rest[k, lane] = rest[k, b]
                block.alpha[k, lane] = alpha[k, b]
        return (constraints[0], constraints[1], block.rest, block.alpha)

    return gather


# Shared values stay scalars, so that a setup without per-trial physics
# compiles as before: a value read per lane from an array that the loop's
# stores might alias is neither hoisted nor vectorised as freely.


def _masses_of_block(mass, lanes, block):
    """The vertex masses as a block's lanes see them: shared [V] as they are, or
    each trial's own [V, B] gathered into block.mass [V, L] (`_mass_row`)."""


@overload(_masses_of_block)
def _masses_of_block_impl(mass, lanes, block):
    if mass.ndim == 1:
        return lambda mass, lanes, block: mass

    def gather(mass, lanes, block):
        for lane in range(LANES):
            b = lanes[lane] if lanes[lane] >= 0 else lanes[0]
            for i in range(mass.shape[0]):
                block.mass[i, lane] = mass[i, b]
        return block.mass

    return gather


def _surface_of_block(contact, lanes, block):
    """(friction, thickness, half edge) as a block's lanes see them: three shared
    scalars as they are, or each trial's own [3, B] gathered into block.friction,
    block.thickness and block.half_edge [L] (`_lane_value`)."""


@overload(_surface_of_block)
def _surface_of_block_impl(contact, lanes, block):
    if isinstance(contact, types.BaseTuple):
        return lambda contact, lanes, block: contact

    def gather(contact, lanes, block):
        for lane in range(LANES):
            b = lanes[lane] if lanes[lane] >= 0 else lanes[0]
            block.friction[lane] = contact[0, b]
            block.thickness[lane] = contact[1, b]
            block.half_edge[lane] = contact[2, b]
        return (block.friction, block.thickness, block.half_edge)

    return gather


def _mass_row(masses, i):
    """Vertex i's mass: a scalar for shared masses [V], its row [L] of block.mass."""


@overload(_mass_row)
def _mass_row_impl(masses, i):
    return lambda masses, i: masses[i]


def _lane_value(values, lane):
    """A lane's value: a shared scalar itself, or element `lane` of a per-lane [L]."""


@overload(_lane_value)
def _lane_value_impl(values, lane):
    if isinstance(values, types.Array):
        return lambda values, lane: values[lane]
    return lambda values, lane: values


@jit
def _load_block(x, v, w, held, lanes, block):
    for lane in range(LANES):
        b = lanes[lane] if lanes[lane] >= 0 else lanes[0]
        for i in range(x.shape[1]):
            block.x[i, W + lane] = w[i, b]
            for c in range(3):
                block.x[i, c * LANES + lane] = x[c, i, b]
                block.v[i, c * LANES + lane] = v[c, i, b]
        if held.on:
            block.pin_vertex[lane] = held.vertex[b]
            for c in range(3):
                block.pin[0, c * LANES + lane] = held.target[c, b]
                block.pin[1, c * LANES + lane] = held.velocity[c, b]
            for i in range(x.shape[1]):
                block.tether[i, lane] = held.tether[i, b]


@jit
def _store_block(x, v, held, lanes, block):
    for lane in range(LANES):
        b = lanes[lane]
        if b < 0:
            continue
        for i in range(x.shape[1]):
            for c in range(3):
                x[c, i, b] = block.x[i, c * LANES + lane]
                v[c, i, b] = block.v[i, c * LANES + lane]
        if held.on:
            for c in range(3):
                held.target[c, b] = block.pin[0, c * LANES + lane]


# --- one substep ----------------------------------------------------------------------


@jit
def substep(block, masses, constraints, edges, scene, surface, held, keep, dt, self_contact,
            self_horizon):  # fmt: skip
    """Gravity, the pin, one constraint pass, the tethers, self-contacts, contacts, velocities.

    Self-contacts go before the scene's, so that the floor and hanger have the
    last word: a layer pushed by another never ends inside them.
    """
    x, v, x_prev = block.x, block.v, block.x_prev
    gravity_dt = block.scratch[: 3 * LANES]
    for c in range(3):
        gravity_dt[c * LANES : (c + 1) * LANES] = scene.gravity[c] * dt
    if held:
        _hold_and_move(block, masses, keep, dt, gravity_dt)
    else:
        _integrate(x, x_prev, v, gravity_dt, dt)
    if held:
        target = block.pin[0]
        for lane in range(LANES):
            for c in range(3):
                x[block.pin_vertex[lane], c * LANES + lane] = target[c * LANES + lane]
    project_distances(x, *constraints)
    if held:
        _tethers(x, block.pin[0], block.tether)
    if self_contact.on:
        # Searched again first if some lane has moved further than the last
        # search allowed for (this substep's move so far included), so that no
        # lane's contacts depend on when another lane had it searched.
        if self_outran(block, self_contact):
            find_self_contacts(block, self_contact, self_horizon)
        if self_contact.count[0]:
            collide_self(block, self_contact)
    collide(block, edges, scene, surface)
    _velocities(block, ONE / dt, dt)


@jit
def _integrate(x, x_prev, v, gravity_dt, dt):
    """Keep the substep's start, add gravity_dt to the velocities, move: one pass."""
    for i in range(x.shape[0]):
        xi, qi, vi = x[i], x_prev[i], v[i]
        for k in range(3 * LANES):
            qi[k] = xi[k]
            vi[k] += gravity_dt[k]
            xi[k] = qi[k] + vi[k] * dt


@jit
def _velocities(block, inv_dt, dt):
    """Velocities from the substep's move; the largest move adds to each lane's travel."""
    x, x_prev, v = block.x, block.x_prev, block.v
    fastest = block.scratch[:LANES]
    fastest[:] = ZERO
    for i in range(x.shape[0]):
        xi, qi, vi = x[i], x_prev[i], v[i]
        for k in range(3 * LANES):
            vi[k] = (xi[k] - qi[k]) * inv_dt
        for lane in range(LANES):
            s2 = (
                vi[X + lane] * vi[X + lane]
                + vi[Y + lane] * vi[Y + lane]
                + vi[Z + lane] * vi[Z + lane]
            )
            fastest[lane] = s2 if s2 > fastest[lane] else fastest[lane]
    for lane in range(LANES):
        block.travel[1, lane] += math.sqrt(fastest[lane]) * dt


@jit
def _outran(block):
    """Whether a vertex of some lane may have moved further than the last search allowed for.

    The search bounds travel by velocity, but a constraint pass can move a
    vertex further: at release, the cloth stretched by the pin recoils from
    rest, up to 13x the bound in the first 8 substeps. Then search again.
    """
    for lane in range(LANES):
        if block.travel[1, lane] > block.travel[0, lane]:
            return True
    return False


@jit
def _hold_and_move(block, masses, keep, dt, gravity_dt):
    """A held substep's start: gravity, then motion relative to the pin decayed and the
    spin about the pin's vertical removed; then the move, and the pin's.

    (solver._hold_yaw says why a pinch grip needs the spin removed.) Two
    passes over the block, each row's loops back to back while it is in cache.
    """
    x, v, x_prev, target, velocity = block.x, block.v, block.x_prev, block.pin[0], block.pin[1]
    num, den = block.spin[:LANES], block.spin[LANES:]
    num[:] = ZERO
    den[:] = ZERO
    for i in range(x.shape[0]):
        xi, vi, m = x[i], v[i], _mass_row(masses, i)
        for k in range(3 * LANES):
            vi[k] = velocity[k] + ((vi[k] + gravity_dt[k]) - velocity[k]) * keep
        for lane in range(LANES):
            rx, ry = xi[X + lane] - target[X + lane], xi[Y + lane] - target[Y + lane]
            num[lane] += _lane_value(m, lane) * (rx * vi[Y + lane] - ry * vi[X + lane])
            den[lane] += _lane_value(m, lane) * (rx * rx + ry * ry)
    for lane in range(LANES):
        num[lane] = num[lane] / max(den[lane], TINY)
    for i in range(x.shape[0]):
        xi, vi, qi = x[i], v[i], x_prev[i]
        for lane in range(LANES):
            rx, ry = xi[X + lane] - target[X + lane], xi[Y + lane] - target[Y + lane]
            vi[X + lane] += num[lane] * ry
            vi[Y + lane] -= num[lane] * rx
        for k in range(3 * LANES):
            qi[k] = xi[k]
            xi[k] = qi[k] + vi[k] * dt
    for k in range(3 * LANES):
        target[k] += velocity[k] * dt


@jit
def project_distances(x, ci, cj, rest, alpha):
    """One Gauss-Seidel pass of XPBD distance constraints, in the order given.

    Constraints come colour by colour, and no two of a colour share a vertex,
    so this sequential pass equals the torch solver's colour-parallel one.
    """
    flat = x.reshape(x.size)
    for k in range(ci.shape[0]):
        _project_distance(flat, ci[k], cj[k], _rest_of(rest, k), alpha, k)


def _rest_of(rest, k):
    """Constraint k's rest length as a scalar when shared [C] (so that the pass
    compiles as it did before trials had their own), or the per-lane rows
    [C, LANES] for `_Lanes.per_constraint`."""


@overload(_rest_of)
def _rest_of_impl(rest, k):
    if rest.ndim == 1:
        return lambda rest, k: rest[k]
    return lambda rest, k: rest


@intrinsic
def _project_distance(typingctx, flat, i, j, rest, alpha, k):
    """The distance constraint between vertices i and j, in every lane of a block at once.

    Written as LLVM vector code, because a lane loop cannot say what this can:
    all the lanes' loads come before their stores. LLVM cannot prove rows i
    and j apart, so it guarded the loop with a run-time check that they do not
    overlap, about 150 scalar instructions per constraint next to 140 of
    arithmetic; this runs the pass 1.6x as fast, with bit-identical results.
    The arithmetic is the lane loop's, operation for operation:

        d = x_i - x_j;  length = |d|
        dlam = (rest - length) / max(w_i + w_j + alpha, TINY)   # one pass: lambda starts at 0
        x_i += w_i dlam / max(length, SMALL) d;  x_j -= w_j dlam / max(length, SMALL) d

    `rest` is the constraint's shared rest length or the rows per lane
    [C, LANES]; `alpha` the constraints' shared alphas [C] or a row per lane
    [C, LANES] (`_Lanes.per_constraint`); k is the constraint's index in them.
    """

    def codegen(context, builder, sig, args):
        rows, row_i, row_j, r, _, k = _Lanes.rows(context, builder, sig, args)
        if isinstance(sig.args[3], types.Float):
            r = rows.splat(r)
        else:
            r = rows.per_constraint(sig.args[3], r, k)
        a = rows.per_constraint(sig.args[4], args[4], k)
        xi, xj = row_i.load(), row_j.load()  # [x, y, z, w], each across the lanes
        d = [xi[c] - xj[c] for c in range(3)]
        length = rows.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        dlam = (r - length) / rows.max(xi[W_ROW] + xj[W_ROW] + a, TINY)
        scale = dlam / rows.max(length, SMALL)
        si, sj = xi[W_ROW] * scale, xj[W_ROW] * scale
        row_i.store([xi[c] + si * d[c] for c in range(3)])
        row_j.store([xj[c] - sj * d[c] for c in range(3)])
        return context.get_dummy_value()

    return types.void(flat, i, j, rest, alpha, k), codegen


@jit
def _tethers(x, target, tether):
    """No vertex farther from the pin than its geodesic rest distance (solver._project_tethers)."""
    for i in range(x.shape[0]):
        xi, limit = x[i], tether[i]
        for lane in range(LANES):
            r0 = xi[X + lane] - target[X + lane]
            r1 = xi[Y + lane] - target[Y + lane]
            r2 = xi[Z + lane] - target[Z + lane]
            dist = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
            f = max(dist - limit[lane], ZERO) / max(dist, SMALL)
            xi[X + lane] -= f * r0
            xi[Y + lane] -= f * r1
            xi[Z + lane] -= f * r2


@jit
def damp_deformation(block, masses, fraction):
    """Remove `fraction` of each vertex's velocity relative to its trial's rigid motion.

    As solver.damp_deformation: the rigid motion (translation and rotation,
    Mueller et al. 2007) is kept, so damping never slows free fall or a free
    spin. Sums run per lane in float64, in a fixed order: a trial's result
    does not depend on the other trials of its batch (in torch it does, by
    rounding, which a drop's chaos then amplifies).
    """
    x, v = block.x, block.v
    s = np.zeros((16, LANES), np.float64)  # the per-lane sums, named below
    for i in range(x.shape[0]):
        xi, vi, row = x[i], v[i], _mass_row(masses, i)
        for lane in range(LANES):
            m = np.float64(_lane_value(row, lane))
            for c in range(3):
                s[c, lane] += m * xi[c * LANES + lane]
                s[3 + c, lane] += m * vi[c * LANES + lane]
    total = np.zeros(LANES, np.float64)
    for i in range(x.shape[0]):
        row = _mass_row(masses, i)
        for lane in range(LANES):
            total[lane] += _lane_value(row, lane)
    for k in range(6):
        for lane in range(LANES):
            s[k, lane] /= total[lane]  # centre of mass (0-2) and its velocity (3-5)
    for i in range(x.shape[0]):
        xi, vi, row = x[i], v[i], _mass_row(masses, i)
        for lane in range(LANES):
            m = np.float64(_lane_value(row, lane))
            r0, r1, r2 = (
                xi[X + lane] - s[0, lane],
                xi[Y + lane] - s[1, lane],
                xi[Z + lane] - s[2, lane],
            )
            u0, u1, u2 = (
                vi[X + lane] - s[3, lane],
                vi[Y + lane] - s[4, lane],
                vi[Z + lane] - s[5, lane],
            )
            s[6, lane] += m * (r1 * u2 - r2 * u1)  # angular momentum (6-8)
            s[7, lane] += m * (r2 * u0 - r0 * u2)
            s[8, lane] += m * (r0 * u1 - r1 * u0)
            s[9, lane] += m * r0 * r0  # second moments (9-14): xx, yy, zz, xy, xz, yz
            s[10, lane] += m * r1 * r1
            s[11, lane] += m * r2 * r2
            s[12, lane] += m * r0 * r1
            s[13, lane] += m * r0 * r2
            s[14, lane] += m * r1 * r2
    omega = block.scratch[: 3 * LANES]
    for lane in range(LANES):
        w0, w1, w2 = _spin(s[:, lane])
        omega[X + lane], omega[Y + lane], omega[Z + lane] = w0, w1, w2
    f = np.float64(fraction)
    for i in range(x.shape[0]):
        xi, vi = x[i], v[i]
        for lane in range(LANES):
            r0, r1, r2 = (
                xi[X + lane] - s[0, lane],
                xi[Y + lane] - s[1, lane],
                xi[Z + lane] - s[2, lane],
            )
            w0, w1, w2 = omega[X + lane], omega[Y + lane], omega[Z + lane]
            rigid0 = s[3, lane] + (w1 * r2 - w2 * r1)
            rigid1 = s[4, lane] + (w2 * r0 - w0 * r2)
            rigid2 = s[5, lane] + (w0 * r1 - w1 * r0)
            vi[X + lane] -= F32(f * (vi[X + lane] - rigid0))
            vi[Y + lane] -= F32(f * (vi[Y + lane] - rigid1))
            vi[Z + lane] -= F32(f * (vi[Z + lane] - rigid2))


@jit
def _spin(s):
    """Angular velocity of one trial: its inertia tensor (from the sums s) solved against
    its angular momentum, by Cramer's rule; 1e-9 on the diagonal, as in torch."""
    xx, yy, zz, xy, xz, yz = s[9], s[10], s[11], s[12], s[13], s[14]
    a00, a11, a22 = yy + zz + 1e-9, xx + zz + 1e-9, xx + yy + 1e-9
    a01, a02, a12 = -xy, -xz, -yz
    c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
    c11, c12, c22 = a00 * a22 - a02 * a02, a01 * a02 - a00 * a12, a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    l0, l1, l2 = s[6] / det, s[7] / det, s[8] / det
    return (
        c00 * l0 + c01 * l1 + c02 * l2,
        c01 * l0 + c11 * l1 + c12 * l2,
        c02 * l0 + c12 * l1 + c22 * l2,
    )


# --- contact candidates -------------------------------------------------------------


@jit
def find_contacts(block, edges, scene, horizon, surface):
    """The block's vertices and edges that may touch a capsule within `horizon` s.

    As `Contacts.find`: a vertex moves at most (|v| + g t) t in time t, and an
    edge's closest point is within half its length of an end.
    """
    x, v, reach = block.x, block.v, block.reach
    gx, gy, gz = scene.gravity[0], scene.gravity[1], scene.gravity[2]
    g = math.sqrt(gx * gx + gy * gy + gz * gz)
    reach[:] = ZERO
    for i in range(x.shape[0]):
        vi = v[i]
        for lane in range(LANES):
            vx, vy, vz = vi[X + lane], vi[Y + lane], vi[Z + lane]
            reach[lane] = max(reach[lane], vx * vx + vy * vy + vz * vz)
    for lane in range(LANES):
        travel = (math.sqrt(reach[lane]) + g * horizon) * horizon
        reach[lane] = _lane_value(surface[1], lane) + travel * MARGIN + SLACK
        block.travel[0, lane] = travel * MARGIN + SLACK
        block.travel[1, lane] = ZERO
    # A vertex is a candidate in a lane where its distance is below reach; an
    # edge where an end is within reach plus half an edge. `gap`, the least
    # (distance - reach) over the lanes, rules most out before any lane is read.
    # A capsule beyond the block's bounding box by more than that rules out
    # every vertex at once (a hanger's base while the garment is held above).
    low, high, farthest = _block_bounds(block)
    near = np.empty(scene.capsules.shape[0], np.bool_)
    for c in range(scene.capsules.shape[0]):
        cap = scene.capsules[c]
        pad = cap[6] + farthest + edges[2]
        near[c] = True
        for k in range(3):
            lo, hi = min(cap[k], cap[3 + k]) - pad, max(cap[k], cap[3 + k]) + pad
            near[c] = near[c] and lo <= high[k] and hi >= low[k]
        if not near[c]:
            block.gap[c, :] = INF
    margin = block.scratch[:LANES]
    for i in range(x.shape[0]):
        xi = x[i]
        for c in range(scene.capsules.shape[0]):
            if not near[c]:
                continue
            cap, sdi = scene.capsules[c], block.sd[c, i]
            for lane in range(LANES):
                sdi[lane] = _capsule_sd(xi[X + lane], xi[Y + lane], xi[Z + lane], cap)[0]
                margin[lane] = sdi[lane] - reach[lane]
            block.gap[c, i] = _least(margin)
    _find_vertices(block, scene.capsules.shape[0])
    _find_edges(edges, scene.capsules, block, surface[2])
    _mark_boxes(block, scene, low, high, farthest)
    _find_ground(block, scene)


@jit
def _block_bounds(block):
    """The block's bounding box over its vertices and lanes, and its largest reach.

    NaNs (a diverged lane) are left out, as `_least` leaves them out.
    """
    x, bounds = block.x, block.bounds
    bounds[:3] = INF
    bounds[3:] = -INF
    for i in range(x.shape[0]):
        xi = x[i]
        for c in range(3):
            lo, hi = bounds[c], bounds[3 + c]
            for lane in range(LANES):
                p = xi[c * LANES + lane]
                lo[lane] = p if p < lo[lane] else lo[lane]
                hi[lane] = p if p > hi[lane] else hi[lane]
    low, high = np.empty(3, F32), np.empty(3, F32)
    for c in range(3):
        low[c] = _least(bounds[c])
        high[c] = -_least(-bounds[3 + c])
    return low, high, -_least(-block.reach)


@jit
def _mark_boxes(block, scene, low, high, farthest):
    """box_on: 1 for the boxes that a vertex of the block may come within reach of."""
    pad = farthest + GROUND_SLACK
    for b in range(scene.boxes.shape[0]):
        box = scene.boxes[b]
        c, s = abs(box[6]), abs(box[7])
        extent = (c * box[3] + s * box[4] + pad, s * box[3] + c * box[4] + pad, box[5] + pad)
        on = True
        for k in range(3):
            on = on and box[k] - extent[k] <= high[k] and box[k] + extent[k] >= low[k]
        block.box_on[b] = 1 if on else 0


@jit
def _find_ground(block, scene):
    """The vertices within reach of a plane or box in some lane, with GROUND_SLACK to spare.

    Boxes that no vertex of the block can reach (`box_on`) are left out, and
    each ground vertex keeps the boxes it is near (`ground_boxes`), and per
    lane (`box_lanes`, `box_pairs`): a box farther than reach from a vertex in
    a lane cannot touch it there before the next search.
    """
    x, counts, margin = block.x, block.counts, block.scratch[:LANES]
    reach = block.scratch[LANES : 2 * LANES]
    reach[:] = block.reach
    for lane in range(LANES):
        reach[lane] += GROUND_SLACK
    counts[3] = 0
    block.box_count[0] = 0
    lane_boxes = block.lane_boxes
    for i in range(x.shape[0]):
        xi, nearest, near_boxes = x[i], INF, 0
        lane_boxes[:] = 0
        for p in range(scene.planes.shape[0]):
            q = scene.planes[p]
            for lane in range(LANES):
                sd = ((xi[X + lane] - q[0]) * q[3] + (xi[Y + lane] - q[1]) * q[4]
                      + (xi[Z + lane] - q[2]) * q[5])  # fmt: skip
                margin[lane] = sd - reach[lane]
            nearest = min(nearest, _least(margin))
        for b in range(scene.boxes.shape[0]):
            if not block.box_on[b]:
                continue
            box = scene.boxes[b]
            for lane in range(LANES):
                margin[lane] = _box_gap(xi[X + lane], xi[Y + lane], xi[Z + lane], box) - reach[lane]
            least = _least(margin)
            if least < ZERO:
                bit = _box_bit(b)
                near_boxes |= bit
                for lane in range(LANES):
                    lane_boxes[lane] |= bit if margin[lane] < ZERO else 0
            nearest = min(nearest, least)
        if near_boxes:
            _list_box_lanes(block, i)
        if nearest < ZERO:
            block.ground[counts[3]] = i
            block.ground_boxes[counts[3]] = near_boxes
            counts[3] += 1


@jit
def _list_box_lanes(block, i):
    """Vertex i's lanes near a box: marked in box_lanes, listed in box_pairs."""
    n = block.box_count[0]
    for lane in range(LANES):
        bits = block.lane_boxes[lane]
        block.box_lanes[i, lane] = ONE if bits else ZERO
        if bits:
            block.box_pairs[n, 0], block.box_pairs[n, 1], block.box_pairs[n, 2] = i, lane, bits
            n += 1
    block.box_count[0] = n


@jit
def _box_bit(b):
    """Box b's bit in a ground vertex's mask; boxes from the 64th on share the last bit."""
    return np.int64(1) << np.int64(min(b, 63))


@jit
def _find_vertices(block, n_capsules):
    """(vertex, lane) pairs within reach of each capsule, capsule by capsule (as in torch)."""
    counts = block.counts
    counts[0] = 0
    for c in range(n_capsules):
        block.vertex_start[c] = counts[0]
        for i in range(block.x.shape[0]):
            if block.gap[c, i] >= ZERO:
                continue
            sdi = block.sd[c, i]
            for lane in range(LANES):
                if sdi[lane] - block.reach[lane] < ZERO:
                    block.near_vertices[counts[0], 0] = i
                    block.near_vertices[counts[0], 1] = lane
                    counts[0] += 1
    block.vertex_start[n_capsules] = counts[0]


@jit
def _least(values):
    """The smallest of values [L], NaNs left out, in a plain loop (see the module docstring).

    A diverged trial's NaN must not hide its block mates' contacts.
    """
    least = INF
    for lane in range(LANES):
        least = values[lane] if values[lane] < least else least
    return least


@jit
def _find_edges(edges, capsules, block, lane_half_edge):
    """(edge, capsule, lane) triples whose edge is within reach of the capsule.

    An edge's points move no further than its ends, so the vertices' bound
    holds for the edge's own distance. The ends' distances rule most edges out
    first: the closest point is within half an edge of an end.
    """
    edge_a, edge_b, half_edge = edges
    gap, counts, x = block.gap, block.counts, block.x
    n_capsules = capsules.shape[0]
    counts[1] = 0
    for c in range(n_capsules):
        block.capsule_start[c] = counts[1]
        cap = capsules[c]
        for e in range(edge_a.shape[0]):
            a, b = edge_a[e], edge_b[e]
            if min(gap[c, a], gap[c, b]) >= half_edge:
                continue
            sa, sb = block.sd[c, a], block.sd[c, b]
            for lane in range(LANES):  # a lane's own margin: its garment may be smaller
                if min(sa[lane], sb[lane]) - block.reach[lane] >= _lane_value(lane_half_edge, lane):
                    continue
                a0, a1, a2 = x[a, X + lane], x[a, Y + lane], x[a, Z + lane]
                d0, d1, d2 = x[b, X + lane] - a0, x[b, Y + lane] - a1, x[b, Z + lane] - a2
                _, g0, g1, g2 = _segment_segment(a0, a1, a2, d0, d1, d2, cap)
                if math.sqrt(g0 * g0 + g1 * g1 + g2 * g2) - cap[6] < block.reach[lane]:
                    block.edge_pairs[counts[1], 0] = _slot(a, lane)
                    block.edge_pairs[counts[1], 1] = _slot(b, lane)
                    counts[1] += 1
    block.capsule_start[n_capsules] = counts[1]


# --- contact response --------------------------------------------------------------


@jit
def collide(block, edges, scene, surface):
    """Edges against capsules, vertices against capsules, then planes and boxes.

    surface: (friction, thickness, half edge), shared scalars or per lane [L].
    """
    if block.counts[1]:
        _collide_edges(block, edges, scene, surface)
    if block.counts[0]:
        _collide_capsule_vertices(block, scene, surface)
    if block.counts[3]:
        _collide_planes_and_boxes(block, scene, surface)


@jit
def _capsule_sd(p0, p1, p2, cap):
    """Signed distance and outward normal of point p to capsule cap [7] (start, end, radius)."""
    ab0, ab1, ab2 = cap[3] - cap[0], cap[4] - cap[1], cap[5] - cap[2]
    r0, r1, r2 = p0 - cap[0], p1 - cap[1], p2 - cap[2]
    t = (r0 * ab0 + r1 * ab1 + r2 * ab2) / max(ab0 * ab0 + ab1 * ab1 + ab2 * ab2, TINY)
    t = min(max(t, ZERO), ONE)
    d0, d1, d2 = r0 - t * ab0, r1 - t * ab1, r2 - t * ab2
    dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    inv = ONE / max(dist, SMALL)
    return dist - cap[6], d0 * inv, d1 * inv, d2 * inv


@jit
def _cancel(friction, t0, t1, t2, depth):
    """Fraction of a slide to cancel: Coulomb friction with the push as normal impulse."""
    slide = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    cancel = min(friction * depth / max(slide, TINY), ONE)
    return cancel if depth > ZERO else ZERO


@jit
def _respond(p0, p1, p2, q0, q1, q2, n0, n1, n2, depth, friction):
    """Point p pushed out by depth along n, less friction's share of its slide from q."""
    p0, p1, p2 = p0 + depth * n0, p1 + depth * n1, p2 + depth * n2
    dx0, dx1, dx2 = p0 - q0, p1 - q1, p2 - q2
    along = dx0 * n0 + dx1 * n1 + dx2 * n2
    t0, t1, t2 = dx0 - along * n0, dx1 - along * n1, dx2 - along * n2
    f = _cancel(friction, t0, t1, t2, depth)
    return p0 - f * t0, p1 - f * t1, p2 - f * t2


@jit
def _collide_capsule_vertices(block, scene, surface):
    """Each candidate (vertex, lane) against its capsule, as `Contacts._capsule_vertices`.

    All corrections are computed from the same positions, in packed chunks
    across the candidates in SIMD, then added in the candidates' order.
    """
    for c in range(scene.capsules.shape[0]):
        first, last = block.vertex_start[c], block.vertex_start[c + 1]
        for start in range(first, last, PACK):
            n = min(PACK, last - start)
            _pack_vertices(block, start, n, surface)
            _vertex_moves(block.pack, block.moves[:, start:], n, scene.capsules[c])
    x, moves = block.x, block.moves
    for k in range(block.counts[0]):
        i, lane = block.near_vertices[k, 0], block.near_vertices[k, 1]
        x[i, X + lane] += moves[0, k]
        x[i, Y + lane] += moves[1, k]
        x[i, Z + lane] += moves[2, k]


@jit
def _pack_vertices(block, start, n, surface):
    """Copy candidates start .. start + n into block.pack: x, y, z, w, the substep's
    start, then the lane's friction and thickness."""
    x, x_prev, pack = block.x, block.x_prev, block.pack
    for k in range(n):
        i, lane = block.near_vertices[start + k, 0], block.near_vertices[start + k, 1]
        for r in range(4):
            pack[r * PACK + k] = x[i, r * LANES + lane]
        for r in range(3):
            pack[(4 + r) * PACK + k] = x_prev[i, r * LANES + lane]
        pack[7 * PACK + k] = _lane_value(surface[0], lane)
        pack[8 * PACK + k] = _lane_value(surface[1], lane)


@jit
def _vertex_moves(pack, moves, n, cap):
    """Corrections [3, n] of n packed vertices by capsule cap, across them in SIMD."""
    for k in range(n):
        p0, p1, p2 = pack[k], pack[PACK + k], pack[2 * PACK + k]
        free = ONE if pack[3 * PACK + k] > ZERO else ZERO  # a held vertex is kinematic
        sd, n0, n1, n2 = _capsule_sd(p0, p1, p2, cap)
        depth = max(pack[8 * PACK + k] - sd, ZERO) * free
        q0, q1, q2 = pack[4 * PACK + k], pack[5 * PACK + k], pack[6 * PACK + k]
        r0, r1, r2 = _respond(p0, p1, p2, q0, q1, q2, n0, n1, n2, depth, pack[7 * PACK + k])
        moves[0, k], moves[1, k], moves[2, k] = r0 - p0, r1 - p1, r2 - p2


@jit
def _collide_planes_and_boxes(block, scene, surface):
    """Each vertex near one against its nearest plane or box (World.signed_distance).

    A box that the last search found far from a vertex (`ground_boxes`) stays
    farther than the cloth's thickness from it, so it cannot be its contact.
    With one plane, the (vertex, lane) pairs near no box have nothing to pick
    between and take the floor's own loop (the common case: a garment on the
    floor); the pairs near a box pick between the plane and those boxes, one
    by one.
    """
    if scene.planes.shape[0] == 1:
        _collide_floor(block, scene, surface)
        _collide_box_pairs(block, scene, surface)
        return
    best = block.scratch[: 4 * LANES]  # distance and normal of the nearest so far
    for k in range(block.counts[3]):
        i, near_boxes = block.ground[k], block.ground_boxes[k]
        xi = block.x[i]
        best[:LANES] = INF
        best[LANES:] = ZERO
        for p in range(scene.planes.shape[0]):
            q = scene.planes[p]
            for lane in range(LANES):
                sd = ((xi[X + lane] - q[0]) * q[3] + (xi[Y + lane] - q[1]) * q[4]
                      + (xi[Z + lane] - q[2]) * q[5])  # fmt: skip
                _keep_nearest(best, lane, sd, q[3], q[4], q[5])
        for b in range(scene.boxes.shape[0]):
            if not near_boxes & _box_bit(b):
                continue
            box = scene.boxes[b]
            for lane in range(LANES):
                sd, n0, n1, n2 = _box_sd(xi[X + lane], xi[Y + lane], xi[Z + lane], box)
                _keep_nearest(best, lane, sd, n0, n1, n2)
        _respond_nearest(xi, block.x_prev[i], best, surface[1], surface[0])


@jit
def _collide_box_pairs(block, scene, surface):
    """Each (vertex, lane) near a box against the nearest of the plane and its boxes."""
    q = scene.planes[0]
    for k in range(block.box_count[0]):
        i, lane, bits = block.box_pairs[k, 0], block.box_pairs[k, 1], block.box_pairs[k, 2]
        xi, qi = block.x[i], block.x_prev[i]
        p0, p1, p2 = xi[X + lane], xi[Y + lane], xi[Z + lane]
        best = (p0 - q[0]) * q[3] + (p1 - q[1]) * q[4] + (p2 - q[2]) * q[5]
        n0, n1, n2 = q[3], q[4], q[5]
        for b in range(scene.boxes.shape[0]):
            if bits & _box_bit(b):
                sd, m0, m1, m2 = _box_sd(p0, p1, p2, scene.boxes[b])
                if sd < best:
                    best, n0, n1, n2 = sd, m0, m1, m2
        free = ONE if xi[W + lane] > ZERO else ZERO
        depth = max(_lane_value(surface[1], lane) - best, ZERO) * free
        r0, r1, r2 = _respond(p0, p1, p2, qi[X + lane], qi[Y + lane], qi[Z + lane],
                              n0, n1, n2, depth, _lane_value(surface[0], lane))  # fmt: skip
        xi[X + lane], xi[Y + lane], xi[Z + lane] = r0, r1, r2


@jit
def _keep_nearest(best, lane, sd, n0, n1, n2):
    closer = sd < best[lane]
    best[lane] = sd if closer else best[lane]
    best[LANES + lane] = n0 if closer else best[LANES + lane]
    best[2 * LANES + lane] = n1 if closer else best[2 * LANES + lane]
    best[3 * LANES + lane] = n2 if closer else best[3 * LANES + lane]


@jit
def _collide_floor(block, scene, surface):
    """As _collide_planes_and_boxes for one plane, on the vertices near no box."""
    q, friction, thickness = scene.planes[0], surface[0], surface[1]
    n0, n1, n2 = q[3], q[4], q[5]
    if n0 == ZERO and n1 == ZERO and n2 == ONE:
        _collide_level_floor(block, q[2], thickness, friction)
        return
    for k in range(block.counts[3]):
        i = block.ground[k]
        xi, qi = block.x[i], block.x_prev[i]
        boxed = block.box_lanes[i] if block.ground_boxes[k] else block.no_boxes
        for lane in range(LANES):
            p0, p1, p2 = xi[X + lane], xi[Y + lane], xi[Z + lane]
            sd = (p0 - q[0]) * n0 + (p1 - q[1]) * n1 + (p2 - q[2]) * n2
            free = ONE - boxed[lane] if xi[W + lane] > ZERO else ZERO
            depth = max(_lane_value(thickness, lane) - sd, ZERO) * free
            r0, r1, r2 = _respond(p0, p1, p2, qi[X + lane], qi[Y + lane], qi[Z + lane],
                                  n0, n1, n2, depth, _lane_value(friction, lane))  # fmt: skip
            xi[X + lane], xi[Y + lane], xi[Z + lane] = r0, r1, r2


@jit
def _collide_level_floor(block, height, thickness, friction):
    """_collide_floor for a floor facing +Z: the same arithmetic less its exact zeros.

    With the normal (0, 0, 1) the push is along z only and the slide is the
    move in x and y, so the result is bit-identical, at half the work.
    """
    for k in range(block.counts[3]):
        i = block.ground[k]
        xi, qi = block.x[i], block.x_prev[i]
        # A lane near a box is the box pairs' (`_collide_box_pairs`): no depth here.
        boxed = block.box_lanes[i] if block.ground_boxes[k] else block.no_boxes
        for lane in range(LANES):
            free = ONE - boxed[lane] if xi[W + lane] > ZERO else ZERO
            depth = max(_lane_value(thickness, lane) - (xi[Z + lane] - height), ZERO) * free
            t0, t1 = xi[X + lane] - qi[X + lane], xi[Y + lane] - qi[Y + lane]
            f = _cancel(_lane_value(friction, lane), t0, t1, ZERO, depth)
            xi[X + lane] -= f * t0
            xi[Y + lane] -= f * t1
            xi[Z + lane] += depth


@jit
def _respond_nearest(xi, qi, best, thickness, friction):
    for lane in range(LANES):
        free = ONE if xi[W + lane] > ZERO else ZERO
        depth = max(_lane_value(thickness, lane) - best[lane], ZERO) * free
        r0, r1, r2 = _respond(xi[X + lane], xi[Y + lane], xi[Z + lane],
                              qi[X + lane], qi[Y + lane], qi[Z + lane],
                              best[LANES + lane], best[2 * LANES + lane], best[3 * LANES + lane],
                              depth, _lane_value(friction, lane))  # fmt: skip
        xi[X + lane], xi[Y + lane], xi[Z + lane] = r0, r1, r2


@jit
def _box_gap(p0, p1, p2, box):
    """A lower bound of the signed distance to a box [8] (its largest per-axis gap).

    Exact inside and off a face; off an edge or corner it is at most sqrt(3)
    times short. The contact search uses it: a vertex it lets in that is not
    in fact near is left where it is by the contact (no depth), so the result
    is the exact search's, at a third of the arithmetic (no root, no division).
    """
    c, s = box[6], box[7]
    dx, dy, dz = p0 - box[0], p1 - box[1], p2 - box[2]
    q0 = abs(c * dx + s * dy) - box[3]
    q1 = abs(-s * dx + c * dy) - box[4]
    q2 = abs(dz) - box[5]
    return max(q0, max(q1, q2))


@jit
def _box_sd(p0, p1, p2, box):
    """Signed distance and outward normal to a box [8] turned about +Z (world.box_distance)."""
    c, s = box[6], box[7]
    dx, dy, dz = p0 - box[0], p1 - box[1], p2 - box[2]
    l0, l1, l2 = c * dx + s * dy, -s * dx + c * dy, dz
    q0, q1, q2 = abs(l0) - box[3], abs(l1) - box[4], abs(l2) - box[5]
    o0, o1, o2 = max(q0, ZERO), max(q1, ZERO), max(q2, ZERO)
    out = math.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
    sd = out + min(max(q0, max(q1, q2)), ZERO)
    # Outside: push along the clamped offset. Inside: leave through the
    # nearest face (the first of equals, as argmax picks).
    inv = ONE / max(out, TINY)
    f0 = ONE if (q0 >= q1) and (q0 >= q2) else ZERO
    f1 = ONE if (f0 == ZERO) and (q1 >= q2) else ZERO
    f2 = ONE - f0 - f1
    n0 = o0 * inv if out > ZERO else f0
    n1 = o1 * inv if out > ZERO else f1
    n2 = o2 * inv if out > ZERO else f2
    n0 = -n0 if l0 < ZERO else n0
    n1 = -n1 if l1 < ZERO else n1
    n2 = -n2 if l2 < ZERO else n2
    return sd, c * n0 - s * n1, s * n0 + c * n1, n2


@jit
def _collide_edges(block, edges, scene, surface):
    """Edges against capsules, as `Contacts._edges`: every edge from the same positions.

    Each contact moves the edge's closest point out along its normal with the
    least vertex motion; a vertex on several contacting edges moves by their
    average, weighted by its share of each. Friction then acts at the
    vertices, against their motion around the capsule's axis.

    Only the pairs in contact add terms, and only their ends move: the other
    candidates' terms are exact zeros, which would leave a vertex unchanged.
    """
    acc, counts = block.acc, block.counts
    counts[2] = 0
    for c in range(scene.capsules.shape[0]):
        first, last = block.capsule_start[c], block.capsule_start[c + 1]
        for start in range(first, last, PACK):
            n = min(PACK, last - start)
            _pack_ends(block, start, n, surface[1])
            _edge_terms(block.pack, block.terms, n, scene.capsules[c])
            _add_terms(block, start, n)
    for k in range(counts[2]):
        i = block.touched[k]
        _edge_vertex_response(block.x[i], block.x_prev[i], acc[i], surface[0])
        acc[i] = ZERO
        block.mark[i] = 0


@jit
def _slot(i, lane):
    """Vertex i's x coordinate in lane `lane`, as an offset into the flattened block.x."""
    return i * 4 * LANES + lane


@jit
def _acc_slot(slot):
    """The same vertex and lane's offset into the flattened block.acc (rows of 7 L)."""
    return slot // (4 * LANES) * 7 * LANES + slot % (4 * LANES)


@jit
def _pack_ends(block, start, n, thickness):
    """Copy the ends of pairs start .. start + n into block.pack, a row per coordinate,
    then the pair's lane's thickness."""
    x, pack, pairs = block.x.reshape(block.x.size), block.pack, block.edge_pairs
    for k in range(n):
        a, b = pairs[start + k, 0], pairs[start + k, 1]
        for r in range(4):  # x, y, z, w at offsets X, Y, Z, W
            pack[r * PACK + k] = x[a + r * LANES]
            pack[(4 + r) * PACK + k] = x[b + r * LANES]
        pack[8 * PACK + k] = _lane_value(thickness, a % (4 * LANES))  # a's lane (`_slot`)


@jit
def _edge_terms(pack, terms, n, cap):
    """Contact terms of n packed edges with capsule cap, across the pairs in SIMD.

    Per end: push (3), radial direction (3) and weight, all zero without contact.
    """
    for k in range(n):
        a0, a1, a2, wa = pack[k], pack[PACK + k], pack[2 * PACK + k], pack[3 * PACK + k]
        b0, b1, b2 = pack[4 * PACK + k], pack[5 * PACK + k], pack[6 * PACK + k]
        wb = pack[7 * PACK + k]
        s, g0, g1, g2 = _segment_segment(a0, a1, a2, b0 - a0, b1 - a1, b2 - a2, cap)
        dist = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        depth = max(cap[6] + pack[8 * PACK + k] - dist, ZERO)
        hit = ONE if depth > ZERO else ZERO
        # Smallest vertex motion that moves the contact point out by `depth`.
        u = ONE - s
        lam = ONE / max(wa * u * u + wb * s * s, TINY)
        along_normal = lam * depth / max(dist, SMALL)
        share_a, share_b = hit * u, hit * s
        push_a, push_b = share_a * wa * u * along_normal, share_b * wb * s * along_normal
        _, ra0, ra1, ra2 = _capsule_sd(a0, a1, a2, cap)
        _, rb0, rb1, rb2 = _capsule_sd(b0, b1, b2, cap)
        terms[k], terms[PACK + k], terms[2 * PACK + k] = push_a * g0, push_a * g1, push_a * g2
        terms[3 * PACK + k], terms[4 * PACK + k] = share_a * ra0, share_a * ra1
        terms[5 * PACK + k], terms[6 * PACK + k] = share_a * ra2, share_a
        terms[7 * PACK + k], terms[8 * PACK + k] = push_b * g0, push_b * g1
        terms[9 * PACK + k], terms[10 * PACK + k] = push_b * g2, share_b * rb0
        terms[11 * PACK + k], terms[12 * PACK + k] = share_b * rb1, share_b * rb2
        terms[13 * PACK + k] = share_b


@jit
def _add_terms(block, start, n):
    """Add the terms of each packed pair in contact to its two ends' sums in block.acc."""
    acc, terms, pairs = block.acc.reshape(block.acc.size), block.terms, block.edge_pairs
    for k in range(n):
        if not terms[6 * PACK + k] + terms[13 * PACK + k] > ZERO:  # the shares sum to 1 in contact
            continue
        a, b = _acc_slot(pairs[start + k, 0]), _acc_slot(pairs[start + k, 1])
        for r in range(7):
            acc[a + r * LANES] += terms[r * PACK + k]
            acc[b + r * LANES] += terms[(7 + r) * PACK + k]
        _touch(block, pairs[start + k, 0] // (4 * LANES))
        _touch(block, pairs[start + k, 1] // (4 * LANES))


@jit
def _touch(block, i):
    """Add vertex i to the substep's touched vertices, once."""
    if block.mark[i] == 0:
        block.mark[i] = 1
        block.touched[block.counts[2]] = i
        block.counts[2] += 1


@jit
def _edge_vertex_response(xi, qi, acc, friction):
    """Move a vertex by its weighted contact pushes, then resist its slide around the axis."""
    for lane in range(LANES):
        weight = max(acc[6 * LANES + lane], TINY)
        m0, m1, m2 = acc[lane] / weight, acc[LANES + lane] / weight, acc[2 * LANES + lane] / weight
        r0, r1, r2 = acc[3 * LANES + lane], acc[4 * LANES + lane], acc[5 * LANES + lane]
        inv = ONE / max(math.sqrt(r0 * r0 + r1 * r1 + r2 * r2), TINY)
        r0, r1, r2 = r0 * inv, r1 * inv, r2 * inv
        p0, p1, p2 = xi[X + lane] + m0, xi[Y + lane] + m1, xi[Z + lane] + m2
        dx0, dx1, dx2 = p0 - qi[X + lane], p1 - qi[Y + lane], p2 - qi[Z + lane]
        along = dx0 * r0 + dx1 * r1 + dx2 * r2
        t0, t1, t2 = dx0 - along * r0, dx1 - along * r1, dx2 - along * r2
        f = _cancel(_lane_value(friction, lane), t0, t1, t2, math.sqrt(m0 * m0 + m1 * m1 + m2 * m2))
        xi[X + lane], xi[Y + lane], xi[Z + lane] = p0 - f * t0, p1 - f * t1, p2 - f * t2


@jit
def _segment_segment(a0, a1, a2, d10, d11, d12, cap):
    """Closest points of segment a + s d1 and the capsule's axis (contact._segment_segment).

    Returns s and the gap vector from the axis's point to the segment's.
    """
    d20, d21, d22 = cap[3] - cap[0], cap[4] - cap[1], cap[5] - cap[2]
    r0, r1, r2 = a0 - cap[0], a1 - cap[1], a2 - cap[2]
    aa = max(d10 * d10 + d11 * d11 + d12 * d12, TINY)
    ee = max(d20 * d20 + d21 * d21 + d22 * d22, TINY)
    f = r0 * d20 + r1 * d21 + r2 * d22
    c = d10 * r0 + d11 * r1 + d12 * r2
    bb = d10 * d20 + d11 * d21 + d12 * d22
    denom = aa * ee - bb * bb
    s = (bb * f - c * ee) / max(denom, TINY) if denom > TINY else ZERO
    s = min(max(s, ZERO), ONE)
    t = (bb * s + f) / ee
    # Clamp t to the axis and recompute s for that t: two flat selects (a
    # nested conditional here stops vectorisation).
    s_low, s_high = min(max(-c / aa, ZERO), ONE), min(max((bb - c) / aa, ZERO), ONE)
    s = s_low if t < ZERO else s
    s = s_high if t > ONE else s
    t = min(max(t, ZERO), ONE)
    g0 = a0 + s * d10 - (cap[0] + t * d20)
    g1 = a1 + s * d11 - (cap[1] + t * d21)
    g2 = a2 + s * d12 - (cap[2] + t * d22)
    return s, g0, g1, g2


# --- self-contact: the garment's vertices against its own triangles -------------------
# Two layers of cloth (a sewn garment, a folded sheet) must not pass through
# each other. Each vertex keeps `distance` from every triangle of the garment
# that is not next to it, on the side it came from: vertex-triangle contacts,
# found with a spatial hash (`find_self_contacts`, every SELF_REFRESH capsule
# searches and whenever a lane outruns it) and resolved in every substep.
# They differ from trial to trial, so they run pair by pair, like the capsule
# contacts, not across lanes.

HASH_A, HASH_B, HASH_C = 73856093, 19349663, 83492791  # Teschner et al. 2003
SELF_REFRESH = 4  # self-contact searches are this many capsule searches apart
EDGE_TOLERANCE = F32(0.01)  # barycentric slack, a fraction of the triangle
MAX_CELLS = 4096  # a triangle spanning more hash cells belongs to a lane that blew up


@jit
def find_self_contacts(block, sc, horizon):
    """Every (vertex, triangle, lane) that may come within `sc.distance` in `horizon` s.

    Layers that touch move together, so the search bounds how far a vertex
    can move relative to its lane's mean motion, |v - v_mean| t, not how far
    it moves (a falling garment's layers do not close in on each other). A
    pair's distance then changes by at most twice that bound, and a vertex
    is a candidate where it lies within the distance plus twice the bound of
    the triangle (tested first on the triangle's bounding box and plane). The
    travel since is tracked (`track_self_travel`, `self_outran`), and once a
    lane exceeds the bound the search runs again. A triangle's candidates are
    listed in vertex order, so a lane's pairs come in an order set by its own
    state alone, whatever else the search finds.
    """
    x, v = block.x, block.v
    n_slots = sc.cursor.shape[0]
    sc.count[0] = 0
    inv = ONE / sc.cell
    _spread(v, sc)
    for lane in range(LANES):
        allowed = math.sqrt(sc.spread[lane]) * horizon * MARGIN + SLACK
        # Between a quarter of the distance and all of it: less would have a
        # garment at rest searched again for its solver's jitter alone; more,
        # for a garment swinging round the bar, would list every pair within a
        # long reach, where searching again sooner costs less.
        allowed = min(max(allowed, QUARTER * sc.distance), sc.distance)
        sc.travel[0, lane] = allowed
        sc.travel[1, lane] = ZERO
        _hash_lane(x, sc, lane, inv, n_slots)
        grow = sc.distance + TWO * allowed
        for t in range(sc.triangles.shape[0]):
            a, b, c = sc.triangles[t, 0], sc.triangles[t, 1], sc.triangles[t, 2]
            n_found = _vertices_near_triangle(sc, grow, inv, n_slots, a, b, c)
            _sort_unique(sc.found, n_found)
            for k in range(n_found):
                i = sc.found[k]
                if i < 0:
                    continue
                if sc.count[0] < sc.pairs.shape[0]:
                    p = sc.pairs[sc.count[0]]
                    p[0], p[1], p[2] = i, t, lane
                    sc.count[0] += 1
                else:
                    sc.count[1] += 1


@jit
def _spread(v, sc):
    """Each lane's largest squared v relative to its mean v (v: [V, 3L] or wider), into
    sc.spread."""
    mean = sc.mean
    mean[:] = ZERO
    for i in range(v.shape[0]):
        vi = v[i]
        for k in range(3 * LANES):
            mean[k] += vi[k]
    scale = ONE / F32(v.shape[0])
    for k in range(3 * LANES):
        mean[k] *= scale
    spread = sc.spread
    spread[:] = ZERO
    for i in range(v.shape[0]):
        vi = v[i]
        for lane in range(LANES):
            dx = vi[X + lane] - mean[X + lane]
            dy = vi[Y + lane] - mean[Y + lane]
            dz = vi[Z + lane] - mean[Z + lane]
            s2 = dx * dx + dy * dy + dz * dz
            spread[lane] = s2 if s2 > spread[lane] else spread[lane]


@jit
def track_self_travel(block, sc, dt):
    """Add each lane's largest move relative to its mean move in this substep to sc.travel[1]."""
    _spread(block.v, sc)
    for lane in range(LANES):
        sc.travel[1, lane] += math.sqrt(sc.spread[lane]) * dt


@jit
def self_outran(block, sc):
    """Whether some lane has moved further, relative to its mean, than the last search
    allowed for: the substeps since, and this one's move so far (x - x_prev)."""
    moves = sc.moves
    x, q = block.x, block.x_prev
    for i in range(x.shape[0]):
        xi, qi, mi = x[i], q[i], moves[i]
        for k in range(3 * LANES):
            mi[k] = xi[k] - qi[k]
    _spread(moves, sc)
    for lane in range(LANES):
        if sc.travel[1, lane] + math.sqrt(sc.spread[lane]) > sc.travel[0, lane]:
            return True
    return False


@jit
def _hash_lane(x, sc, lane, inv, n_slots):
    """Sort the lane's vertices into hash slots (a counting sort): `first`, `entries`.

    The lane's positions are copied to `points`, and in slot order to `sorted_points`,
    so that a search reads them from contiguous rows, not across the block's lanes.
    """
    sc.first[:] = 0
    for i in range(x.shape[0]):
        px, py, pz = x[i, X + lane], x[i, Y + lane], x[i, Z + lane]
        sc.points[i, 0], sc.points[i, 1], sc.points[i, 2] = px, py, pz
        if px != px or py != py or pz != pz or abs(px) + abs(py) + abs(pz) > FAR:
            sc.slot[i] = -1
            continue
        s = _hash_cell(math.floor(px * inv), math.floor(py * inv), math.floor(pz * inv), n_slots)
        sc.slot[i] = s
        sc.first[s + 1] += 1
    for s in range(n_slots):
        sc.first[s + 1] += sc.first[s]
        sc.cursor[s] = sc.first[s]
    for i in range(x.shape[0]):
        s = sc.slot[i]
        if s >= 0:
            e = sc.cursor[s]
            sc.entries[e] = i
            for k in range(3):
                sc.sorted_points[e, k] = sc.points[i, k]
            sc.cursor[s] += 1


@jit
def _hash_cell(ix, iy, iz, n_slots):
    h = (np.int64(ix) * HASH_A) ^ (np.int64(iy) * HASH_B) ^ (np.int64(iz) * HASH_C)
    return abs(h) % n_slots


@jit
def _vertices_near_triangle(sc, grow, inv, n_slots, a, b, c):
    """The lane's vertices within `grow` of the triangle's bounding box and of its plane,
    and not next to a, b or c, into `found`; returns how many.

    Two cells may share a slot, so a vertex can be listed twice (`_sort_unique`
    removes it); the box test rules out the slot's vertices from other cells.
    """
    pts = sc.points
    ax, ay, az = pts[a, 0], pts[a, 1], pts[a, 2]
    bx, by, bz = pts[b, 0], pts[b, 1], pts[b, 2]
    cx, cy, cz = pts[c, 0], pts[c, 1], pts[c, 2]
    lo_x, hi_x = min(ax, bx, cx) - grow, max(ax, bx, cx) + grow
    lo_y, hi_y = min(ay, by, cy) - grow, max(ay, by, cy) + grow
    lo_z, hi_z = min(az, bz, cz) - grow, max(az, bz, cz) + grow
    if not (abs(lo_x) + abs(hi_x) + abs(lo_y) + abs(hi_y) + abs(lo_z) + abs(hi_z) < FAR):
        return 0  # a NaN or a corner far off: the lane has failed
    x0, x1 = math.floor(lo_x * inv), math.floor(hi_x * inv)
    y0, y1 = math.floor(lo_y * inv), math.floor(hi_y * inv)
    z0, z1 = math.floor(lo_z * inv), math.floor(hi_z * inv)
    if (x1 - x0 + 1) * (y1 - y0 + 1) * (z1 - z0 + 1) > MAX_CELLS:
        return 0
    e1x, e1y, e1z = bx - ax, by - ay, bz - az
    e2x, e2y, e2z = cx - ax, cy - ay, cz - az
    nx, ny, nz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
    reach = grow * math.sqrt(nx * nx + ny * ny + nz * nz)  # the plane test, unnormalised
    n = 0
    for ix in range(x0, x1 + 1):
        for iy in range(y0, y1 + 1):
            for iz in range(z0, z1 + 1):
                s = _hash_cell(ix, iy, iz, n_slots)
                for e in range(sc.first[s], sc.first[s + 1]):
                    px, py, pz = (
                        sc.sorted_points[e, 0],
                        sc.sorted_points[e, 1],
                        sc.sorted_points[e, 2],
                    )
                    inside = lo_x <= px <= hi_x and lo_y <= py <= hi_y and lo_z <= pz <= hi_z
                    if not inside:
                        continue
                    if abs((px - ax) * nx + (py - ay) * ny + (pz - az) * nz) >= reach:
                        continue
                    i = sc.entries[e]
                    if sc.skip[i, a] or sc.skip[i, b] or sc.skip[i, c]:
                        continue
                    if n < sc.found.shape[0]:
                        sc.found[n] = i
                        n += 1
    return n


@jit
def _sort_unique(values, n):
    """Sort values[:n] (an insertion sort: lists are short) and mark repeats -1."""
    for k in range(1, n):
        v, j = values[k], k - 1
        while j >= 0 and values[j] > v:
            values[j + 1] = values[j]
            j -= 1
        values[j + 1] = v
    for k in range(n - 1, 0, -1):
        if values[k] == values[k - 1]:
            values[k] = -1


@jit
def collide_self(block, sc):
    """Push each candidate vertex out to `distance` from its triangle, pair by pair.

    Over the triangle's face (the vertex's projection inside it), the vertex
    stays on the side of the plane it was on at the substep's start: one that
    crossed it in this substep is pushed back. Elsewhere it keeps `distance`
    from the triangle's nearest edge or corner, so a layer's border cannot
    slip past another's. The correction is XPBD's with zero compliance for
    C = |p - (u a + v b + w c)| - distance >= 0 (signed along the face's normal
    over the face): the vertex and the triangle's corners move in inverse
    proportion to their masses, the corners by their barycentric weights.
    """
    x, q, h = block.x, block.x_prev, sc.distance
    for k in range(sc.count[0]):
        i, t, lane = sc.pairs[k, 0], sc.pairs[k, 1], sc.pairs[k, 2]
        a, b, c = sc.triangles[t, 0], sc.triangles[t, 1], sc.triangles[t, 2]
        bu, bv, bw, nx, ny, nz, depth = _face_contact(x, q, i, a, b, c, lane, h)
        if not depth > ZERO:
            continue
        wi, wa, wb, wc = x[i, W + lane], x[a, W + lane], x[b, W + lane], x[c, W + lane]
        total = wi + wa * bu * bu + wb * bv * bv + wc * bw * bw
        if not total > TINY:
            continue
        step = depth / total
        _move(x, i, lane, wi * step, nx, ny, nz)
        _move(x, a, lane, -wa * bu * step, nx, ny, nz)
        _move(x, b, lane, -wb * bv * step, nx, ny, nz)
        _move(x, c, lane, -wc * bw * step, nx, ny, nz)


@jit
def _face_contact(x, q, i, a, b, c, lane, h):
    """Vertex i against triangle (a, b, c) in `lane`: the contact point's barycentric
    weights, the unit direction in which the vertex must move, and how far (<= 0: none)."""
    none = (ZERO, ZERO, ZERO, ZERO, ZERO, ZERO, ZERO)
    ax, ay, az = x[a, X + lane], x[a, Y + lane], x[a, Z + lane]
    e1x, e1y, e1z = x[b, X + lane] - ax, x[b, Y + lane] - ay, x[b, Z + lane] - az
    e2x, e2y, e2z = x[c, X + lane] - ax, x[c, Y + lane] - ay, x[c, Z + lane] - az
    nx, ny, nz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
    norm = math.sqrt(nx * nx + ny * ny + nz * nz)
    if not norm > TINY:
        return none
    nx, ny, nz = nx / norm, ny / norm, nz / norm
    dx, dy, dz = x[i, X + lane] - ax, x[i, Y + lane] - ay, x[i, Z + lane] - az
    height = dx * nx + dy * ny + dz * nz
    if abs(height) >= h:
        return none  # the plane is at least this far, so the triangle is
    # Barycentric coordinates of the vertex's projection on the plane.
    fx, fy, fz = dx - height * nx, dy - height * ny, dz - height * nz
    d00 = e1x * e1x + e1y * e1y + e1z * e1z
    d01 = e1x * e2x + e1y * e2y + e1z * e2z
    d11 = e2x * e2x + e2y * e2y + e2z * e2z
    d20 = fx * e1x + fy * e1y + fz * e1z
    d21 = fx * e2x + fy * e2y + fz * e2z
    det = d00 * d11 - d01 * d01
    if not det > TINY * TINY:
        return none
    bv = (d11 * d20 - d01 * d21) / det
    bw = (d00 * d21 - d01 * d20) / det
    bu = ONE - bv - bw
    # Rounding can put a vertex right over a shared edge or corner just outside
    # every triangle at it: a small slack keeps the face's rule for it.
    if bu >= -EDGE_TOLERANCE and bv >= -EDGE_TOLERANCE and bw >= -EDGE_TOLERANCE:
        before = (
            (q[i, X + lane] - q[a, X + lane]) * nx
            + (q[i, Y + lane] - q[a, Y + lane]) * ny
            + (q[i, Z + lane] - q[a, Z + lane]) * nz
        )
        side = ONE if before >= ZERO else -ONE
        bu, bv, bw = max(bu, ZERO), max(bv, ZERO), max(bw, ZERO)
        total = bu + bv + bw
        return (bu / total, bv / total, bw / total, side * nx, side * ny, side * nz,
                h - height * side)  # fmt: skip
    # Off the face: the nearest point of the triangle's three edges.
    best, bu, bv, bw = INF, ZERO, ZERO, ZERO
    for edge in range(3):
        s = _edge_param(dx, dy, dz, e1x, e1y, e1z, e2x, e2y, e2z, edge)
        u, v, w = _edge_weights(edge, s)
        gx, gy, gz = dx - v * e1x - w * e2x, dy - v * e1y - w * e2y, dz - v * e1z - w * e2z
        d2 = gx * gx + gy * gy + gz * gz
        if d2 < best:
            best, bu, bv, bw = d2, u, v, w
    dist = math.sqrt(best)
    if not (dist < h and dist > TINY):
        return none
    gx, gy, gz = dx - bv * e1x - bw * e2x, dy - bv * e1y - bw * e2y, dz - bv * e1z - bw * e2z
    return bu, bv, bw, gx / dist, gy / dist, gz / dist, h - dist


@jit
def _edge_param(dx, dy, dz, e1x, e1y, e1z, e2x, e2y, e2z, edge):
    """Where the point d (relative to corner a) is nearest on edge 0 (a-b), 1 (b-c) or
    2 (c-a), as the fraction s along it, clamped to [0, 1]."""
    if edge == 0:
        ox, oy, oz, sx, sy, sz = ZERO, ZERO, ZERO, e1x, e1y, e1z
    elif edge == 1:
        ox, oy, oz, sx, sy, sz = e1x, e1y, e1z, e2x - e1x, e2y - e1y, e2z - e1z
    else:
        ox, oy, oz, sx, sy, sz = e2x, e2y, e2z, -e2x, -e2y, -e2z
    ss = sx * sx + sy * sy + sz * sz
    if not ss > TINY:
        return ZERO
    s = ((dx - ox) * sx + (dy - oy) * sy + (dz - oz) * sz) / ss
    return min(max(s, ZERO), ONE)


@jit
def _edge_weights(edge, s):
    """The barycentric weights (a, b, c) of the point at fraction s along edge `edge`."""
    if edge == 0:
        return ONE - s, s, ZERO
    if edge == 1:
        return ZERO, ONE - s, s
    return s, ZERO, ONE - s


@jit
def _move(x, i, lane, amount, nx, ny, nz):
    x[i, X + lane] += amount * nx
    x[i, Y + lane] += amount * ny
    x[i, Z + lane] += amount * nz


# --- the settle's first-contact sweep -------------------------------------------------


@jit
def first_contact_lifts(shape, scene, reach, step, max_lift, n):
    """For trial.first_contact_lift: the highest lift k * step, k < n and at most
    max_lift [B], at which garment shape [B, V, 3] is within reach of a primitive.

    Returns float32 lifts [B], -inf where there is none. The scene's distance
    changes by at most the lift's change (it is 1-Lipschitz), so a lift found
    clear by D - reach rules out the grid points less than that away: the scan
    from the top takes strides, not a test at every step.
    """
    out = np.full(shape.shape[0], -INF, F32)
    for b in range(shape.shape[0]):
        k = n - 1
        while k >= 0:
            lift = F32(k) * step
            if lift > max_lift[b]:
                k -= 1
                continue
            gap = _scene_distance(shape[b], lift, scene) - reach
            if gap < ZERO:
                out[b] = lift
                break
            # Less a micrometre, for rounding: a stride never skips a near lift.
            k -= max(1, int(math.ceil((gap - F32(1e-6)) / step)))
    return out


@jit
def _scene_distance(points, lift, scene):
    """Least signed distance of points [V, 3], raised by lift, to any primitive."""
    least = INF
    for i in range(points.shape[0]):
        p0, p1, p2 = points[i, 0], points[i, 1], points[i, 2] + lift
        for q in scene.planes:
            least = min(least, (p0 - q[0]) * q[3] + (p1 - q[1]) * q[4] + (p2 - q[2]) * q[5])
        for c in range(scene.capsules.shape[0]):
            least = min(least, _capsule_sd(p0, p1, p2, scene.capsules[c])[0])
        for b in range(scene.boxes.shape[0]):
            least = min(least, _box_sd(p0, p1, p2, scene.boxes[b])[0])
    return least
