"""
Geometric calibration of a cable robot from its own recordings (numpy core, no rclpy).

Cable i measures ℓ_i = s_i q_i (1 + T_i/EA_i) = L_i(η; a_i, b_i) + offset_i
(:mod:`cdpr_dq.kernel.calibration`): q_i the recorded JointState position, T_i the recorded
effort (the tension, which stretches an elastic cable; the estimator's formula), L_i the
geometric length at the platform pose η. Given N recorded poses, the free parameters p (any
of ``length_offsets``, ``frame_anchors``, ``platform_anchors``, ``position_scales``,
``pulley_radii``: :data:`FREE_KINDS`) minimize

    ½ Σ_k Σ_i r_ki², r_ki = L_i(η_k; p) + offset_i − ℓ_ki,

over all poses at once. With a truth (motion capture: poses of the platform frame in the
robot's world frame) the η_k are known; without one they are unknowns too, 6 per pose, and
only the redundancy of n > 6 cables carries information about p.

The solver is Levenberg-Marquardt on the normal equations (Gauss-Newton model), with the pose
unknowns eliminated block by block (Schur complement): per pose, U_k = Λ_kᵀΛ_k (6×6, Λ of
eq. 66, for the perturbation η_k exp(θ_k)), W_k = Λ_kᵀ J_k (J_k the n×P parameter Jacobian),
and the P×P reduced system (Σ J_kᵀJ_k − W_kᵀU_k⁻¹W_k) Δp = −(g_p − Σ W_kᵀU_k⁻¹ g_k); then
θ_k = −U_k⁻¹(g_k + W_k Δp) and η_k ← η_k normalize(1 + θ_k) (eq. 79). The cost is linear in
N: 500 poses × 8 cables × 56 parameters are a few milliseconds per iteration.

Identifiability is read from the singular values of the reduced Jacobian (J_k projected off
the span of Λ_k, columns scaled to unit norm). Without a truth, some combinations are never
observable, whatever the data: moving or turning all frame anchors together (and the poses
with them) only moves the world frame, and moving or turning all platform anchors together
only moves the platform frame. Those combinations (:class:`Gauge`) are held at their nominal
values (the step is kept orthogonal to them) and reported in plain words. Any other
combination the data cannot determine stops the calibration, naming the parameters to drop.
The parameters' covariance is σ̂² (JᵀJ)⁻¹ on the remaining subspace, σ̂² the residual sum of
squares over its degrees of freedom.

Without a truth the poses start from forward kinematics with the nominal robot, and a few
land in wrong basins; three safeguards keep them from holding the fit in a local minimum: the
per-cable scalars are fitted first (continuation), poses that fit badly are solved again
with the robot of each converged fit (re-seeding), and poses that still do not fit are left
out (outliers), each judged again after every refit.

Elastic cables (``cable_stiffness``) need the recorded tensions: without them the stretch
(ℓ T/EA, centimetres on a large robot) is known only through the platform's static
equilibrium, which itself depends on the offsets being calibrated (an offset error δ changes
a tension by δ EA/ℓ) and on the platform's mass properties; a fit that ignored it would put
the stretch into the offsets and scales. :func:`check_stretch` refuses that case.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from typing import Callable, Optional, Sequence

import numpy as np
import yaml

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.estimation.fk import ForwardKinematics
from cdpr_dq.model.inputs import read_yaml
from cdpr_dq.kernel import calibration as kernel_calibration
from cdpr_dq.kernel import kernel_input
from cdpr_dq.model.robot import CableRobot, RobotConfigError, UnknownParameterWarning
from cdpr_dq.motion.simulation import elastic


class CalibrationError(ValueError):
    """A calibration that cannot be done or did not succeed; the message is one line."""


@dataclasses.dataclass(frozen=True)
class ParameterKind:
    """
    One kind of per-cable parameter that ``--free`` may name.

    Attributes
    ----------
    name : str
        The ``--free`` name, the robot file key and the CableRobot field.
    per_cable : int
        Numbers per cable (1, or 3 for a point).
    columns : tuple of int or None
        (start, stop) of its derivatives in the kernel's per-cable block
        (:mod:`cdpr_dq.kernel.calibration`); None: not derived yet.
    neutral : float or None
        The value a robot file means by leaving the key out (an offset of 0, a scale of 1),
        so that a calibrated file may add it; None: a file must have the key to calibrate it.
    components : tuple of str
        Names of the numbers of one cable (``('x', 'y', 'z')`` for points).
    unit : str
        Unit of the values ('m', or '' for a ratio).

    """

    name: str
    per_cable: int
    columns: Optional[tuple]
    neutral: Optional[float]
    components: tuple = ('',)
    unit: str = 'm'


FREE_KINDS = (
    ParameterKind('length_offsets', 1, (kernel_calibration.OFFSET_COLUMN,
                                        kernel_calibration.OFFSET_COLUMN + 1), 0.0),
    ParameterKind('frame_anchors', 3, kernel_calibration.FRAME_ANCHOR_COLUMNS, None,
                  ('x', 'y', 'z')),
    ParameterKind('platform_anchors', 3, kernel_calibration.PLATFORM_ANCHOR_COLUMNS, None,
                  ('x', 'y', 'z')),
    ParameterKind('pulley_radii', 1, (kernel_calibration.RADIUS_COLUMN,
                                      kernel_calibration.RADIUS_COLUMN + 1), None),
    ParameterKind('position_scales', 1, (kernel_calibration.SCALE_COLUMN,
                                         kernel_calibration.SCALE_COLUMN + 1), 1.0, unit=''),
)
"""Every parameter kind ``--free`` accepts, in the order of the parameter vector."""
KINDS_BY_NAME = {kind.name: kind for kind in FREE_KINDS}

RANK_TOLERANCE = 1e-6
"""Singular values (of the column-scaled reduced Jacobian) below this times the largest are
zero: the normal equations hold the rest to ~1e-8 relative, and a direction that weak would
have a standard deviation of metres at 0.1 mm noise."""
GAUGE_TOLERANCE = 1e-3
"""A gauge direction is in the null space when its distance to it is below this (unit vector)."""
MAX_ITERATIONS = 100
COST_TOLERANCE = 1e-12
"""Converged when an accepted step lowers the cost by less than this fraction."""
STEP_TOLERANCE = 1e-10
"""Converged when no parameter and no pose coordinate moves by more than this (m, rad)."""
MAX_DAMPING = 1e12
SEARCH_MARGIN = 0.1
"""Initial poses are searched in the workspace grown by this fraction of its extent."""
OUTLIER_FACTOR = 6.0
"""A pose whose RMS residual exceeds this times the median after a fit is left out (a glitch,
or a pose in a wrong basin); with Gaussian noise on 8 cables that is beyond 1e-9 odds."""
MAX_OUTLIER_ROUNDS = 3
MAX_CANDIDATES = 20_000
"""Recorded poses considered for the well-spread subsample (evenly thinned beyond this)."""
MAX_RESEEDS = 10
"""Rounds of re-solving the poses by forward kinematics after a converged fit."""
RESEED_GAIN = 0.5
"""A re-solved pose replaces the fitted one when its squared residual is below this fraction."""


def free_kinds(names: Sequence[str]) -> tuple:
    """Return the kinds named (in FREE_KINDS order); CalibrationError for an unknown name."""
    unknown = [name for name in names if name not in KINDS_BY_NAME]
    if unknown:
        raise CalibrationError(f'--free: unknown parameter {", ".join(unknown)} (known: '
                               f'{", ".join(KINDS_BY_NAME)})')
    if not names:
        raise CalibrationError('--free: no parameter to calibrate')
    return tuple(kind for kind in FREE_KINDS if kind.name in names)


def default_free(with_truth: bool) -> tuple:
    """Return the default free kinds: length_offsets, plus frame_anchors with a truth."""
    return free_kinds(('length_offsets', 'frame_anchors') if with_truth
                      else ('length_offsets',))


# ----------------------------------------------------------------------------------------------
# The parameter vector


@dataclasses.dataclass(frozen=True)
class ParameterLayout:
    """
    Where each free parameter sits in the vector p: kind by kind, cable by cable, component.

    ``kinds`` are ParameterKinds, ``cable_names`` the robot's.
    """

    kinds: tuple
    cable_names: tuple

    @property
    def n(self) -> int:
        """Return the number of cables."""
        return len(self.cable_names)

    @property
    def size(self) -> int:
        """Return P, the length of p."""
        return sum(kind.per_cable for kind in self.kinds) * self.n

    def slices(self) -> dict:
        """Return the slice of p of each kind, by name."""
        out, start = {}, 0
        for kind in self.kinds:
            out[kind.name] = slice(start, start + kind.per_cable * self.n)
            start += kind.per_cable * self.n
        return out

    def labels(self) -> list:
        """Return one label per entry of p: ``length_offsets[c1]``, ``frame_anchors[c1].x``."""
        return [f'{kind.name}[{cable}]' + (f'.{component}' if component else '')
                for kind in self.kinds for cable in self.cable_names
                for component in kind.components]

    def kind_of(self) -> np.ndarray:
        """Return the index (into ``kinds``) of each entry of p."""
        return np.concatenate([np.full(kind.per_cable * self.n, k)
                               for k, kind in enumerate(self.kinds)])

    def values(self, robot: CableRobot) -> np.ndarray:
        """Return p of ``robot`` (a kind the robot leaves unset takes its neutral value)."""
        return np.concatenate([current_values(robot, kind).ravel() for kind in self.kinds])

    def robot_with(self, robot: CableRobot, p: np.ndarray) -> CableRobot:
        """Return ``robot`` with the free parameters set from ``p`` (validated again)."""
        fields = {kind.name: p[part].reshape(self.n, kind.per_cable).squeeze(-1)
                  if kind.per_cable == 1 else p[part].reshape(self.n, kind.per_cable)
                  for kind, part in zip(self.kinds, self.slices().values())}
        return dataclasses.replace(robot, **fields)

    def jacobian(self, derivatives: np.ndarray) -> np.ndarray:
        """Return ∂r/∂p (N, n, P) from the kernel's per-cable blocks (N, n, columns)."""
        count = derivatives.shape[0]
        out = np.zeros((count, self.n, self.size))
        cables = np.arange(self.n)
        for kind, part in zip(self.kinds, self.slices().values()):
            start, stop = kind.columns
            columns = part.start + cables[:, None] * kind.per_cable + np.arange(kind.per_cable)
            out[:, cables[:, None], columns] = derivatives[:, :, start:stop]
        return out


def current_values(robot: CableRobot, kind: ParameterKind) -> np.ndarray:
    """Return the robot's values of ``kind`` (n, per_cable), the neutral value when unset."""
    value = getattr(robot, kind.name)
    if value is None:
        return np.full((robot.n, kind.per_cable), kind.neutral)
    return np.asarray(value, dtype=float).reshape(robot.n, kind.per_cable)


def check_free(robot: CableRobot, kinds: Sequence[ParameterKind], source: str) -> None:
    """
    Check that ``robot`` (read from ``source``) has every free kind; CalibrationError if not.

    A kind without a neutral value that the file leaves out (pulley radii) cannot be calibrated
    from this file.
    """
    for kind in kinds:
        value = getattr(robot, kind.name)
        if value is None and kind.neutral is None:
            raise CalibrationError(f'--free {kind.name}: {source} has no {kind.name}; add it '
                                   'to the file or drop it from --free')


def check_stretch(robot: CableRobot, tensions: Optional[np.ndarray], source: str) -> None:
    """
    Refuse elastic cables without recorded tensions (CalibrationError naming the cure).

    ``source`` names where the readings come from. See the module docstring for why the
    stretch cannot be left out, nor recovered from the lengths alone by this fit.
    """
    if tensions is None and elastic(robot):
        raise CalibrationError(
            f'{source}: no tensions (JointState.effort) but the robot\'s cables are elastic '
            '(cable_stiffness): their stretch would go into the calibrated offsets; record '
            'the tensions, or calibrate a copy of the robot file without cable_stiffness '
            'knowing that the offsets then absorb the stretch')


@dataclasses.dataclass(frozen=True)
class Readings:
    """
    Recorded winch readings and tensions, row by row (N, n), as C arrays for the kernel.

    ``tensions`` are zeros when none were recorded (``measured`` false): no stretch.
    """

    positions: np.ndarray
    tensions: np.ndarray
    measured: bool

    @classmethod
    def of(cls, positions: np.ndarray, tensions: Optional[np.ndarray] = None) -> 'Readings':
        """Return the readings of ``positions`` and ``tensions`` (N, n; None: not recorded)."""
        positions = kernel_input(np.asarray(positions, dtype=float))
        if tensions is None:
            return cls(positions, np.zeros(positions.shape), False)
        tensions = kernel_input(np.asarray(tensions, dtype=float))
        if tensions.shape != positions.shape:
            raise ValueError(f'tensions must have the shape of the positions {positions.shape}, '
                             f'got {tensions.shape}')
        return cls(positions, tensions, True)

    def __len__(self) -> int:
        """Return the number of rows."""
        return len(self.positions)

    def __getitem__(self, rows) -> 'Readings':
        """Return the readings of ``rows`` (an index array or mask)."""
        return Readings(kernel_input(self.positions[rows]), kernel_input(self.tensions[rows]),
                        self.measured)

    def lengths(self, robot: CableRobot) -> np.ndarray:
        """Return the lengths they measure with ``robot``, m (``robot.measured_lengths``)."""
        return robot.measured_lengths(self.positions, self.tensions if self.measured else None)


# ----------------------------------------------------------------------------------------------
# Unobservable combinations without a truth


@dataclasses.dataclass(frozen=True)
class Gauge:
    """
    Parameter changes that moving the poses can undo exactly, so no length data determines.

    ``vectors`` (P, k) are the directions in p; ``description`` says what they are. An
    ``always`` gauge is held whether or not the data leave it undetermined to first order.
    """

    description: str
    vectors: np.ndarray
    always: bool = False


def gauges(layout: ParameterLayout, robot: CableRobot) -> list:
    """
    Return the gauges of the free parameters when the poses are unknown.

    Shifting every frame anchor by c (with every pose t → t + c), or turning them about the
    world origin (a_i → Ω a_i, η → Ω η), leaves every length; so does shifting every
    platform anchor by c (t → t − R c), or turning them (b_i → Ω b_i, R → R Ωᵀ). To first
    order δa_i = c, ω × a_i and δb_i = c, ω × b_i.

    Swivelling pulleys break the turn of the frame anchors: their axes (not calibrated) stay
    put, so a turn about any axis but one they all share changes the lengths, by the pulley
    arcs only. The data see it too weakly to fit (fitted on a simulated CoGiRo, 200 poses:
    the frame anchors came out 10 cm off, the estimator's poses 4 cm), so it is held at the
    drawing's (``always``), as a lab keeps its world frame's vertical from the drawing.
    """
    out = []
    slices = layout.slices()
    axes = np.eye(3)
    pulleys = robot.pulley_radii is not None and bool(np.any(robot.pulley_radii > 0))
    for name, where in (('frame_anchors', 'the world frame'),
                        ('platform_anchors', 'the platform frame')):
        if name not in slices:
            continue
        points = current_values(robot, KINDS_BY_NAME[name])
        shift = np.zeros((layout.size, 3))
        turn = np.zeros((layout.size, 3))
        for axis in range(3):
            shift[slices[name], axis] = np.tile(axes[axis], layout.n)
            turn[slices[name], axis] = np.cross(axes[axis], points).ravel()
        words = name.replace('_', ' ')
        out.append(Gauge(f'a common shift of all {words} is unobservable without a truth '
                         f'topic (it only moves {where})', shift))
        if pulleys and name == 'frame_anchors':
            out.append(Gauge(f'a common rotation of all {words} is nearly unobservable '
                             f'without a truth topic (it turns {where}; only the pulleys\' '
                             'fixed swivel axes see it, weakly)', turn, always=True))
        else:
            out.append(Gauge(f'a common rotation of all {words} is unobservable without a '
                             f'truth topic (it only turns {where})', turn))
    scaled = ('frame_anchors', 'platform_anchors', 'position_scales')
    offsets = current_values(robot, KINDS_BY_NAME['length_offsets'])
    offsets_follow = 'length_offsets' in slices or not np.any(offsets)
    if all(name in slices for name in scaled) and offsets_follow:
        # Scaling the whole geometry, the offsets and the scales by c scales every residual
        # by c: noise-free data cannot tell c, and noisy data pull it to 0 (a shrinking
        # robot fits better), so this one is always held.
        size = np.zeros((layout.size, 1))
        for name in scaled + ('length_offsets',):
            if name in slices:
                size[slices[name], 0] = current_values(robot, KINDS_BY_NAME[name]).ravel()
        out.append(Gauge('a common scale of the anchors, offsets and position scales is '
                         'unobservable without a truth topic (it only changes the unit of '
                         'length)', size, always=True))
    return out


# ----------------------------------------------------------------------------------------------
# Identifiability


@dataclasses.dataclass(frozen=True)
class Identifiability:
    """
    What the data determine, from the reduced Jacobian at one point of the fit.

    Attributes
    ----------
    size : int
        P, the number of free parameters.
    rank : int
        Numerical rank of the reduced Jacobian (RANK_TOLERANCE).
    condition : float
        Its condition number over the determined directions (columns scaled to unit norm).
    singular_values : ndarray
        All of them, largest first (columns scaled to unit norm).
    unobservable : list of str
        The gauges (held at the nominal values), in plain words.
    undetermined : list of str
        Other undetermined combinations, each as its leading terms (empty when identifiable).
    drop : list of str
        Free kinds of which dropping any one makes the problem identifiable (when undetermined).
    weakest : str
        The least determined combination (leading terms).
    weakest_vector : ndarray (P,)
        That combination as a unit vector of parameter changes (empty without any).

    """

    size: int
    rank: int
    condition: float
    singular_values: np.ndarray
    unobservable: list
    undetermined: list
    drop: list
    weakest: str
    weakest_vector: np.ndarray


def _orthonormal(vectors: np.ndarray, tolerance: float = 1e-9) -> np.ndarray:
    """Return an orthonormal basis (P, k) of the span of the columns of ``vectors``."""
    if vectors.shape[1] == 0:
        return vectors
    left, values, _ = np.linalg.svd(vectors, full_matrices=False)
    return left[:, values > tolerance * max(values[0], 1e-300)]


def _remainder(vectors: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Return an orthonormal basis of what of the unit columns ``vectors`` ``basis`` lacks."""
    rest = vectors - basis @ (basis.T @ vectors)
    left, values, _ = np.linalg.svd(rest, full_matrices=False)
    return left[:, values > GAUGE_TOLERANCE]


def _complement(basis: np.ndarray, size: int) -> np.ndarray:
    """Return an orthonormal basis of the orthogonal complement of ``basis`` (P, k) in R^P."""
    if basis.shape[1] == 0:
        return np.eye(size)
    left, _, _ = np.linalg.svd(basis, full_matrices=True)
    return left[:, basis.shape[1]:]


def describe(vector: np.ndarray, labels: Sequence[str], terms: int = 4) -> str:
    """Return a combination of parameters as its leading terms, e.g. ``0.71 a − 0.71 b``."""
    vector = vector / np.max(np.abs(vector))
    order = [k for k in np.argsort(-np.abs(vector)) if abs(vector[k]) >= 0.2][:terms]
    text = ''
    for k in order:
        sign = '-' if vector[k] < 0 else '+'
        text += f' {sign} {abs(vector[k]):.2g} {labels[k]}' if text else \
            f'{"-" if sign == "-" else ""}{abs(vector[k]):.2g} {labels[k]}'
    rest = int(np.sum(np.abs(vector) >= 0.2)) - len(order)
    return text + (f' (+{rest} smaller terms)' if rest > 0 else '')


def _gram(a: np.ndarray, b: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Return aᵀb of tall matrices (m, P) and (m, Q) (b = a by default), or aᵀb of a vector b.

    einsum's own loops rather than BLAS: OpenBLAS's threaded dgemm took 77 ms for the
    4000×56 Gram of a 500-pose fit on the 2 shared cores under load (0.6 ms single-threaded,
    19 ms this way), and its threaded SVD of the same matrix 394 ms (13 ms single-threaded).
    """
    b = a if b is None else b
    return np.einsum('ki,k...->i...', a, b)


def _spectrum(reduced: np.ndarray) -> tuple:
    """
    Return (singular values, right singular vectors (P, P), column scales), largest first.

    Of the reduced Jacobian with its columns scaled to unit norm, from the eigenvalues of its
    Gram matrix (:func:`_gram`): exact to ~1e-8 of the largest, below RANK_TOLERANCE.
    """
    scale = np.linalg.norm(reduced, axis=0)
    scale[scale == 0.0] = 1.0
    scaled = reduced / scale
    eigenvalues, vectors = np.linalg.eigh(_gram(scaled))
    return np.sqrt(np.maximum(eigenvalues[::-1], 0.0)), vectors[:, ::-1], scale


def _null_space(reduced: np.ndarray) -> tuple:
    """Return (singular values, null basis (P, k), column scales) of a reduced Jacobian."""
    values, vectors, scale = _spectrum(reduced)
    null = values < RANK_TOLERANCE * values[0] if values.size and values[0] > 0 else \
        np.ones(values.size, dtype=bool)
    return values, vectors[:, null], scale


def _explained(null: np.ndarray, scale: np.ndarray, candidates: Sequence[Gauge]) -> list:
    """Return the gauges whose every direction lies in the null space (scaled coordinates)."""
    out = []
    for gauge in candidates:
        if gauge.always:
            out.append(gauge)
            continue
        scaled = gauge.vectors * scale[:, None]
        scaled = scaled / np.linalg.norm(scaled, axis=0)
        off = scaled - null @ (null.T @ scaled)
        if null.shape[1] and np.all(np.linalg.norm(off, axis=0) < GAUGE_TOLERANCE):
            out.append(gauge)
    return out


def _undetermined_basis(null: np.ndarray, scale: np.ndarray, explained: Sequence[Gauge]):
    """Return the null directions that no gauge explains, scaled coordinates (P, k)."""
    if not explained:
        return null
    held = _orthonormal(np.hstack([g.vectors * scale[:, None] for g in explained]))
    return _remainder(null, held)


def identifiability(reduced: np.ndarray, layout: ParameterLayout,
                    candidates: Sequence[Gauge]) -> Identifiability:
    """
    Return the identifiability of the parameters from the reduced Jacobian (m, P).

    ``candidates`` are the gauges that may hold (none with a truth).
    """
    labels = layout.labels()
    values, vectors, scale = _spectrum(reduced)
    _, null, _ = _null_space(reduced)
    explained = _explained(null, scale, candidates)
    undetermined = _undetermined_basis(null, scale, explained)
    rank = values.size - null.shape[1]
    described = [describe(undetermined[:, k] / scale, labels)
                 for k in range(undetermined.shape[1])]
    drop = _droppable(reduced, layout, candidates) if described else []
    weakest, weakest_vector = '', np.zeros(0)
    if rank:
        weakest_vector = vectors[:, rank - 1] / scale
        weakest_vector /= np.linalg.norm(weakest_vector)
        weakest = describe(weakest_vector, labels)
    return Identifiability(
        size=layout.size, rank=rank,
        condition=float(values[0] / values[rank - 1]) if rank else math.inf,
        singular_values=values, unobservable=[g.description for g in explained],
        undetermined=described, drop=drop, weakest=weakest, weakest_vector=weakest_vector)


def _droppable(reduced: np.ndarray, layout: ParameterLayout,
               candidates: Sequence[Gauge]) -> list:
    """Return the free kinds of which dropping any one leaves no undetermined combination."""
    if len(layout.kinds) < 2:
        return []
    out = []
    kind_of = layout.kind_of()
    for k, kind in enumerate(layout.kinds):
        keep = kind_of != k
        sub = [Gauge(g.description, g.vectors[keep], g.always) for g in candidates
               if not np.any(g.vectors[~keep])]
        _, null, scale = _null_space(reduced[:, keep])
        if _undetermined_basis(null, scale, _explained(null, scale, sub)).shape[1] == 0:
            out.append(kind.name)
    return out


# ----------------------------------------------------------------------------------------------
# Pose selection


def pose_features(poses: np.ndarray, characteristic_length: float) -> np.ndarray:
    """
    Return points (N, 7) whose distances measure how far apart poses are, m.

    The position t and 2l·Q (Q with w >= 0): for nearby orientations 2|ΔQ| is the rotation
    angle, so 2l|ΔQ| is how far it moves a point at the characteristic length l (eq. 11).
    """
    quaternion, position = dq.to_quaternion_translation(poses)
    quaternion = np.where(quaternion[:, :1] < 0.0, -quaternion, quaternion)
    return np.hstack([position, 2.0 * characteristic_length * quaternion])


def well_spread(features: np.ndarray, count: int) -> np.ndarray:
    """
    Return the indices of ``count`` well-spread rows of ``features`` (farthest-point sampling).

    Starts from the row farthest from the mean, then adds the row farthest from those chosen,
    so the chosen set covers the recorded poses evenly; sorted, deterministic.
    """
    total = len(features)
    if count >= total:
        return np.arange(total)
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = int(np.argmax(np.sum((features - features.mean(axis=0)) ** 2, axis=1)))
    distance = np.sum((features - features[chosen[0]]) ** 2, axis=1)
    for k in range(1, count):
        chosen[k] = int(np.argmax(distance))
        np.minimum(distance, np.sum((features - features[chosen[k]]) ** 2, axis=1),
                   out=distance)
    return np.sort(chosen)


def select_poses(robot: CableRobot, positions: np.ndarray, truth: Optional[np.ndarray],
                 count: int, progress: Optional[Callable[[int, int], None]] = None,
                 tensions: Optional[np.ndarray] = None) -> tuple:
    """
    Return (indices, initial poses or None) of ``count`` well-spread rows of ``positions``.

    ``tensions`` (N, n): the recorded tensions, which stretch elastic cables.

    The poses compared are the truth, or else forward kinematics with the nominal robot
    (whose rows that do not converge are left out; their poses are the fit's initial poses).
    Beyond MAX_CANDIDATES rows, rows evenly spaced in time are considered.
    """
    candidates = np.arange(len(positions))
    if len(candidates) > MAX_CANDIDATES:
        candidates = np.unique(np.linspace(0, len(positions) - 1, MAX_CANDIDATES).astype(int))
    if truth is not None:
        poses = truth[candidates]
    else:
        if progress is not None:
            progress(0, 1)
        check_stretch(robot, tensions, 'the readings')
        poses, converged = initial_poses(robot, Readings.of(positions, tensions)[candidates])
        candidates, poses = candidates[converged], poses[converged]
        if progress is not None:
            progress(1, 1)
    chosen = well_spread(pose_features(poses, robot.characteristic_length), count)
    return candidates[chosen], (None if truth is not None else poses[chosen])


def _search_solver(robot: CableRobot) -> ForwardKinematics:
    """
    Return forward kinematics of ``robot`` within its workspace grown by SEARCH_MARGIN.

    Recordings pass the nominal bounds (a spline overshoots its waypoints), and a pose held
    on a bound would be a wrong one.
    """
    if robot.workspace_min is not None:
        margin = SEARCH_MARGIN * (robot.workspace_max - robot.workspace_min)
        robot = dataclasses.replace(robot, workspace_min=robot.workspace_min - margin,
                                    workspace_max=robot.workspace_max + margin)
    return ForwardKinematics(robot)


def initial_poses(robot: CableRobot, readings: Readings,
                  starts: Optional[np.ndarray] = None) -> tuple:
    """
    Return (poses (N, 8), converged (N,)) from forward kinematics of ``readings`` with ``robot``.

    Each row is a cold start (the rows of a subsample are far apart), or warm-started from
    ``starts`` (N, 8), within the workspace grown by SEARCH_MARGIN.
    """
    result = _search_solver(robot).solve_batch(readings.lengths(robot), starts)
    return result.pose, result.converged


# ----------------------------------------------------------------------------------------------
# The fit


@dataclasses.dataclass(frozen=True)
class Calibration:
    """
    The result of :func:`calibrate`.

    Attributes
    ----------
    robot : CableRobot
        The calibrated robot.
    nominal : CableRobot
        The robot it started from.
    layout : ParameterLayout
        What p holds (``layout.labels()`` names each entry).
    initial, values, stddev : ndarray (P,)
        p before and after, and the standard deviation of each calibrated value (same units).
    covariance : ndarray (P, P)
        σ̂² (JᵀJ)⁻¹ of the calibrated values, on the subspace the held gauges leave.
    rms_before, rms_after : ndarray (n,)
        RMS residual of each cable before (nominal robot, poses fitted to it or the truth) and
        after, m.
    noise : float
        σ̂, the length noise the residuals imply, m.
    identifiability : Identifiability
        At the solution.
    poses : ndarray (N, 8)
        The poses of the fit (the truth, or the fitted poses).
    iterations : int
        Levenberg-Marquardt iterations.
    seconds : float
        Wall time of the fit.
    with_truth : bool
        Whether the poses were known.
    held : ndarray (P, g)
        Orthonormal basis of the gauge directions held at the nominal values (none with a
        truth): every change of p is orthogonal to them.
    kept : ndarray (M,) int
        The rows of the input the fit kept (the others were outliers); ``poses`` and the
        residual RMS are over these.
    count : int
        The number of input rows.

    """

    robot: CableRobot
    nominal: CableRobot
    layout: ParameterLayout
    initial: np.ndarray
    values: np.ndarray
    stddev: np.ndarray
    covariance: np.ndarray
    rms_before: np.ndarray
    rms_after: np.ndarray
    noise: float
    identifiability: Identifiability
    poses: np.ndarray
    iterations: int
    seconds: float
    with_truth: bool
    held: np.ndarray
    kept: np.ndarray
    count: int

    def stddev_of(self, vector: np.ndarray) -> float:
        """Return the standard deviation of the combination vector · p of the values."""
        return float(np.sqrt(max(vector @ self.covariance @ vector, 0.0)))

    def identifiable_part(self, change: np.ndarray) -> np.ndarray:
        """Return a change of p (P,) without its components along the held gauges."""
        return change - self.held @ (self.held.T @ change)


@dataclasses.dataclass
class _Point:
    """One point of the fit: parameters, poses, and the residuals and Jacobians there."""

    p: np.ndarray
    poses: np.ndarray
    robot: CableRobot
    residual: np.ndarray
    lam: np.ndarray
    jacobian: np.ndarray

    @property
    def cost(self) -> float:
        return 0.5 * float(np.sum(self.residual ** 2))


def _evaluate(layout: ParameterLayout, nominal: CableRobot, p: np.ndarray, poses: np.ndarray,
              readings: Readings) -> _Point:
    robot = layout.robot_with(nominal, p)
    count, n = readings.positions.shape
    residual = np.empty((count, n))
    lam = np.empty((count, n, 6))
    derivatives = np.empty((count, n, kernel_calibration.DERIVATIVE_COLUMNS))
    kernel_calibration.calibration_rows(kernel_input(robot.kernel_model), kernel_input(poses),
                                        readings.positions, readings.tensions, residual,
                                        lam, derivatives)
    return _Point(p, poses, robot, residual, lam, layout.jacobian(derivatives))


def _damped(matrix: np.ndarray, mu: float) -> np.ndarray:
    """Return matrix + μ diag(matrix) (Marquardt), floored so that zero rows are damped too."""
    diagonal = np.diagonal(matrix, axis1=-2, axis2=-1)
    floor = 1e-12 * np.max(diagonal, axis=-1, keepdims=True) + 1e-300
    return matrix + mu * np.einsum('...i,ij->...ij', np.maximum(diagonal, floor),
                                   np.eye(matrix.shape[-1]))


def _step(point: _Point, mu: float, basis: np.ndarray, with_truth: bool) -> tuple:
    """
    Return the damped Gauss-Newton step (Δp, θ (N, 6) or None, predicted cost decrease).

    The pose blocks are eliminated by their Schur complement; Δp = basis z stays in the span
    of ``basis`` (orthogonal to the held gauges).
    """
    count, n, size = point.jacobian.shape
    flat = point.jacobian.reshape(-1, size)
    normal = _gram(flat)
    gradient = _gram(flat, point.residual.ravel())
    if with_truth:
        reduced, rhs = _damped(normal, mu), gradient
    else:
        lam_t = point.lam.transpose(0, 2, 1)
        blocks = _damped(lam_t @ point.lam, mu)
        coupling = lam_t @ point.jacobian                              # (N, 6, P)
        pose_gradient = np.einsum('kai,ki->ka', lam_t, point.residual)  # (N, 6)
        inverse = np.linalg.inv(blocks)
        solved = inverse @ coupling
        solved_gradient = np.einsum('kab,kb->ka', inverse, pose_gradient)
        stacked = coupling.reshape(-1, size)
        reduced = _damped(normal, mu) - _gram(stacked, solved.reshape(-1, size))
        rhs = gradient - _gram(stacked, solved_gradient.ravel())
    z = np.linalg.solve(basis.T @ reduced @ basis, -(basis.T @ rhs))
    dp = basis @ z
    theta = None
    if not with_truth:
        theta = -(solved_gradient + solved @ dp)
    # The Gauss-Newton model's decrease, −gᵀδ − ½ δᵀJᵀJδ, over all unknowns.
    change = np.einsum('kp,p->k', flat, dp)
    if theta is not None:
        change = change + np.einsum('kia,ka->ki', point.lam, theta).ravel()
    predicted = -(point.residual.ravel() @ change) - 0.5 * change @ change
    return dp, theta, predicted


def _retract(poses: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Return η normalize(1 + θ) (eq. 79) of each pose (N, 8) and step (N, 6)."""
    return dq.multiply(poses, dq.normalize(dq.IDENTITY + dq.from_pure(theta)))


def reduced_jacobian(point: _Point, with_truth: bool) -> np.ndarray:
    """
    Return the parameter Jacobian with the poses' influence projected out, (N n, P).

    Row block k is (I − Λ_k (Λ_kᵀΛ_k)⁻¹ Λ_kᵀ) J_k: what a parameter change does to the
    lengths that no pose change can undo. With a truth the poses are known: J itself.
    """
    count, n, size = point.jacobian.shape
    if with_truth:
        return point.jacobian.reshape(-1, size)
    lam_t = point.lam.transpose(0, 2, 1)
    solved = np.linalg.solve(lam_t @ point.lam, lam_t @ point.jacobian)
    return (point.jacobian - point.lam @ solved).reshape(-1, size)


def minimum_poses(n: int, size: int, with_truth: bool) -> int:
    """
    Return the fewest poses a fit of ``size`` parameters needs on an ``n``-cable robot.

    Twice as many equations as unknowns: each pose gives n lengths, and costs 6 unknowns of
    its own without a truth, so N (n − 6) >= 2P (N n >= 2P with a truth).
    """
    per_pose = n if with_truth else n - 6
    return math.ceil(2 * size / per_pose) if per_pose > 0 else 0


def calibrate(robot: CableRobot, positions: np.ndarray, kinds: Sequence[ParameterKind],
              truth: Optional[np.ndarray] = None, poses: Optional[np.ndarray] = None,
              progress: Optional[Callable[[int, int], None]] = None,
              max_iterations: int = MAX_ITERATIONS,
              tensions: Optional[np.ndarray] = None) -> Calibration:
    """
    Fit the free parameters ``kinds`` of ``robot`` to recorded cable positions (N, n).

    ``truth`` (N, 8): the known platform poses (world frame); without it the poses are fitted
    too, from ``poses`` or from forward kinematics with ``robot``. ``progress(done, total)``
    is called after each iteration. ``tensions`` (N, n): the recorded tensions, N, which
    stretch elastic cables; an elastic robot without them is refused (:func:`check_stretch`).

    Raises
    ------
    CalibrationError
        A kind the robot lacks, elastic cables without tensions, too few poses, a problem
        the data cannot determine (naming the parameters to drop), or a fit that does not
        converge.

    """
    start = time.perf_counter()
    with_truth = truth is not None
    check_free(robot, kinds, 'the robot file')
    check_stretch(robot, tensions, 'the readings')
    readings = Readings.of(positions, tensions)
    count, n = readings.positions.shape
    if n != robot.n:
        raise ValueError(f'positions must have {robot.n} columns, got {n}')
    layout = ParameterLayout(tuple(kinds), robot.cable_names)
    if not with_truth and n <= 6:
        raise CalibrationError(f'a {n}-cable robot has no redundant cable: its lengths alone '
                               'cannot calibrate it; give a --truth-topic')
    needed = minimum_poses(n, layout.size, with_truth)
    if count < needed:
        raise CalibrationError(
            f'too few poses: {count} for {layout.size} free parameters on {n} cables; need at '
            f'least {needed}{"" if with_truth else " without a truth topic"}')
    if with_truth:
        poses = kernel_input(truth)
    elif poses is None:
        poses = initial_poses(robot, readings)[0]
    nominal_gauges = [] if with_truth else gauges(layout, robot)
    point = _evaluate(layout, robot, layout.values(robot), kernel_input(poses), readings)
    before = point
    report = identifiability(reduced_jacobian(point, with_truth), layout, nominal_gauges)
    if report.undetermined:
        raise CalibrationError(_undetermined_message(report))
    # The gauges hold the nominal values: every step is orthogonal to their nominal
    # directions, a linear constraint transversal to the (slightly curved) unobservable set.
    held = [g.vectors for g in nominal_gauges if g.description in report.unobservable]
    held = _orthonormal(np.hstack(held)) if held else np.zeros((layout.size, 0))
    basis = _complement(held, layout.size)
    iterations = 0
    scalar = tuple(kind for kind in kinds if kind.per_cable == 1)
    if not with_truth and scalar and len(scalar) < len(kinds):
        # Continuation: first the well-conditioned per-cable scalars (offsets, scales) with
        # the poses, which brings the poses that forward kinematics with the nominal robot
        # put centimetres off back to millimetres; from there the whole geometry.
        stage_layout = ParameterLayout(scalar, robot.cable_names)
        stage = _evaluate(stage_layout, robot, stage_layout.values(robot), point.poses,
                          readings)
        stage, iterations = _solve(stage_layout, robot, stage, readings,
                                   np.eye(stage_layout.size), False, progress, max_iterations)
        point = _evaluate(layout, robot, layout.values(stage.robot), stage.poses, readings)
    point, more = _solve(layout, robot, point, readings, basis, with_truth, progress,
                         max_iterations)
    iterations += more
    point, kept, more = _without_outliers(layout, robot, point, readings, basis, with_truth,
                                          progress, max_iterations, needed)
    iterations += more
    report = identifiability(reduced_jacobian(point, with_truth), layout,
                             [] if with_truth else gauges(layout, point.robot))
    covariance, noise = _covariance(point, basis, with_truth)
    return Calibration(
        robot=point.robot, nominal=robot, layout=layout, initial=before.p, values=point.p,
        stddev=np.sqrt(np.maximum(np.diagonal(covariance), 0.0)), covariance=covariance,
        rms_before=np.sqrt(np.mean(before.residual[kept] ** 2, axis=0)),
        rms_after=np.sqrt(np.mean(point.residual ** 2, axis=0)), noise=noise,
        identifiability=report, poses=point.poses, iterations=iterations,
        seconds=time.perf_counter() - start, with_truth=with_truth, held=held, kept=kept,
        count=count)


def _without_outliers(layout: ParameterLayout, nominal: CableRobot, point: _Point,
                      readings: Readings, basis: np.ndarray, with_truth: bool, progress,
                      max_iterations: int, needed: int) -> tuple:
    """
    Return (solution, kept rows, iterations) after leaving out the poses that do not fit.

    A pose whose RMS residual exceeds OUTLIER_FACTOR times the median of the kept ones is
    left out and the fit repeated; every pose is judged again against each new fit (the
    left-out poses re-solved by forward kinematics warm-started where they were), so that
    poses a glitch dragged off with it come back once it is gone.
    """
    count = len(readings)
    kept = np.arange(count)
    poses = point.poses.copy()
    iterations = 0
    for _ in range(MAX_OUTLIER_ROUNDS):
        poses[kept] = point.poses
        rest = np.setdiff1d(np.arange(count), kept)
        if rest.size and not with_truth:
            poses[rest] = initial_poses(point.robot, readings[rest], poses[rest])[0]
        residual = _evaluate(layout, nominal, point.p, kernel_input(poses), readings).residual
        pose_rms = np.sqrt(np.mean(residual ** 2, axis=1))
        fits = np.flatnonzero(pose_rms <= OUTLIER_FACTOR * np.median(pose_rms[kept]))
        if np.array_equal(fits, kept):
            break
        if len(fits) < needed:
            raise CalibrationError(
                f'too few poses: {len(fits)} of {count} fit the model (the rest have residuals '
                f'above {OUTLIER_FACTOR:g} times the median); need at least {needed}')
        kept = fits
        point = _evaluate(layout, nominal, point.p, kernel_input(poses[kept]),
                          readings[kept])
        point, more = _solve(layout, nominal, point, readings[kept], basis,
                             with_truth, progress, max_iterations)
        iterations += more
    return point, kept, iterations


def _solve(layout: ParameterLayout, nominal: CableRobot, point: _Point, readings: Readings,
           basis: np.ndarray, with_truth: bool, progress, max_iterations: int) -> tuple:
    """Return (solution, iterations) of the fit from ``point``, re-seeding stuck poses."""
    point, iterations = _fit(layout, nominal, point, readings, basis, with_truth, progress,
                             max_iterations)
    for _ in range(0 if with_truth else MAX_RESEEDS):
        point, more = _reseeded(layout, nominal, point, readings, basis, progress,
                                max_iterations)
        if not more:
            break
        iterations += more
    return point, iterations


def _reseeded(layout: ParameterLayout, nominal: CableRobot, point: _Point,
              readings: Readings, basis: np.ndarray, progress, max_iterations: int) -> tuple:
    """
    Return the fit again from better poses where forward kinematics finds them.

    A few poses that forward kinematics with the nominal robot puts in the wrong basin
    (10 cm to 80 cm off, seen at ill-conditioned poses with 20 mm offset errors) hold the
    joint fit in a local minimum. Solved again with the robot of that minimum, from cold
    starts and, for the poses that fit worst, warm-started from the fitted pose of the pose
    whose recorded lengths are nearest, they fit their lengths far better; the fit restarts
    from them. Returns (point, 0) when no pose improves by half its squared residual.
    """
    fitted = np.sum(point.residual ** 2, axis=1)
    candidates = [initial_poses(point.robot, readings)[0]]
    worst = fitted > OUTLIER_FACTOR ** 2 * np.median(fitted)
    if np.any(worst) and not np.all(worst):
        good = np.flatnonzero(~worst)
        distance = np.linalg.norm(readings.positions[worst][:, None, :]
                                  - readings.positions[good][None], axis=2)
        warm = point.poses.copy()
        warm[worst] = initial_poses(point.robot, readings[worst],
                                    point.poses[good[np.argmin(distance, axis=1)]])[0]
        candidates.append(warm)
    fits = np.array([np.sum(_evaluate(layout, nominal, point.p, kernel_input(poses),
                                      readings).residual ** 2, axis=1)
                     for poses in candidates])
    choice = np.argmin(fits, axis=0)
    better = fits[choice, np.arange(len(fitted))] < RESEED_GAIN * fitted
    if not np.any(better):
        return point, 0
    poses = np.where(better[:, None], np.stack(candidates)[choice, np.arange(len(fitted))],
                     point.poses)
    start = _evaluate(layout, nominal, point.p, kernel_input(poses), readings)
    return _fit(layout, nominal, start, readings, basis, False, progress, max_iterations)


def _undetermined_message(report: Identifiability) -> str:
    count = len(report.undetermined)
    what = f'{count} combination{"s" if count > 1 else ""} of the free parameters'
    if report.drop:
        advice = f'drop {" or ".join(report.drop)} from --free'
    else:
        advice = 'drop parameters from --free or record more varied poses'
    return (f'rank-deficient: the data cannot determine {what}, e.g. {report.undetermined[0]}; '
            f'{advice}')


def _fit(layout: ParameterLayout, nominal: CableRobot, point: _Point, readings: Readings,
         basis: np.ndarray, with_truth: bool, progress, max_iterations: int) -> tuple:
    """Run Levenberg-Marquardt from ``point``; return (solution, iterations)."""
    mu, grow = 1e-4, 2.0
    for iteration in range(1, max_iterations + 1):
        first = True
        while True:
            dp, theta, predicted = _step(point, mu, basis, with_truth)
            if first and mu <= 1.0 and predicted <= COST_TOLERANCE * point.cost:
                # Even the (nearly undamped) Gauss-Newton model predicts no decrease.
                return point, iteration - 1
            first = False
            poses = point.poses if theta is None else _retract(point.poses, theta)
            try:
                trial = _evaluate(layout, nominal, point.p + dp, poses, readings)
            except RobotConfigError:
                trial = None
            gain = -1.0 if trial is None or not np.isfinite(trial.cost) else \
                (point.cost - trial.cost) / max(predicted, 1e-300)
            if gain > 0.0:
                break
            mu *= grow
            grow *= 2.0
            if mu > MAX_DAMPING:
                raise CalibrationError(
                    f'the fit did not converge: no step lowers the cost after {iteration} '
                    f'iterations (RMS residual {_rms(point) * 1e3:.3g} mm); check that the '
                    'robot file and the recording belong together')
        mu *= max(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
        grow = 2.0
        decrease = point.cost - trial.cost
        moved = max(np.max(np.abs(dp), initial=0.0),
                    0.0 if theta is None else float(np.max(np.abs(theta))))
        point = trial
        if progress is not None:
            progress(iteration, max_iterations)
        if decrease <= COST_TOLERANCE * (point.cost + decrease) or moved <= STEP_TOLERANCE:
            return point, iteration
    raise CalibrationError(f'the fit did not converge in {max_iterations} iterations (RMS '
                           f'residual {_rms(point) * 1e3:.3g} mm); check that the robot file '
                           'and the recording belong together')


def _rms(point: _Point) -> float:
    return float(np.sqrt(np.mean(point.residual ** 2)))


def _covariance(point: _Point, basis: np.ndarray, with_truth: bool) -> tuple:
    """Return (σ̂²(JᵀJ)⁻¹ of p on the subspace spanned by ``basis``, σ̂)."""
    gram = basis.T @ _gram(reduced_jacobian(point, with_truth)) @ basis
    count, n, _ = point.jacobian.shape
    freedom = count * n - basis.shape[1] - (0 if with_truth else 6 * count)
    noise = math.sqrt(2.0 * point.cost / freedom) if freedom > 0 else math.nan
    values, vectors = np.linalg.eigh(gram)
    return noise ** 2 * basis @ (vectors / values) @ vectors.T @ basis.T, noise


# ----------------------------------------------------------------------------------------------
# The calibrated robot file


FILE_LINE_LENGTH = 99


def number_text(value: float) -> str:
    """Return a float as YAML text to 0.1 µm (0.1 ppm for scales), never in exponent form."""
    text = f'{float(value):.7f}'.rstrip('0')
    text = text + '0' if text.endswith('.') else text
    return '0.0' if text in ('-0.0', '0.0') else text


def flow_list(values: np.ndarray, per_line: int, indent: int) -> str:
    """Return values as a YAML flow sequence, ``per_line`` numbers a line when multi-line."""
    numbers = [number_text(v) for v in np.ravel(values)]
    single = '[' + ', '.join(numbers) + ']'
    if per_line >= len(numbers) and indent + len(single) <= FILE_LINE_LENGTH - 20:
        return single
    per_line = min(per_line, 4)
    lines = [', '.join(numbers[k:k + per_line]) for k in range(0, len(numbers), per_line)]
    pad = ' ' * (indent + 2)
    return '[\n' + ',\n'.join(pad + line for line in lines) + ']'


def _parameters_node(root, path: str):
    """Return the ``ros__parameters`` mapping node that CableRobot.from_yaml reads."""
    if not isinstance(root, yaml.MappingNode) or not root.value:
        raise CalibrationError(f'{path}: expected a mapping of node names to parameters')
    sections = {key.value: value for key, value in root.value}
    section = sections.get('/**', root.value[0][1] if len(root.value) == 1 else None)
    if not isinstance(section, yaml.MappingNode):
        raise CalibrationError(f'{path}: no "/**" section to write the calibration into')
    for key, value in section.value:
        if key.value == 'ros__parameters' and isinstance(value, yaml.MappingNode):
            return value
    raise CalibrationError(f'{path}: no ros__parameters mapping')


def calibrated_file_text(text: str, path: str, updates: dict, header: Sequence[str]) -> str:
    """
    Return the robot file ``text`` with the values of ``updates`` (key → array) replaced.

    Everything else (other keys, comments, layout) is kept byte for byte; a key the file
    lacks is appended to its ``ros__parameters``. ``header`` lines become comments on top.
    Per-cable points are written three numbers a line. The result is checked: it loads back
    with CableRobot.from_yaml semantics to the same parameters but for ``updates``.
    """
    try:
        root = yaml.compose(text)
    except yaml.YAMLError as error:
        raise CalibrationError(f'{path}: cannot parse ({" ".join(str(error).split())})') \
            from None
    parameters = _parameters_node(root, path)
    pairs = {key.value: (key, value) for key, value in parameters.value}
    indent = parameters.value[0][0].start_mark.column if parameters.value else 4
    edits = []
    for name, values in updates.items():
        values = np.asarray(values, dtype=float)
        listed = flow_list(values, 3 if values.ndim == 2 else values.size, indent)
        if name in pairs:
            key, value = pairs[name]
            begin, end = key.end_mark.index, value.end_mark.index
            replaced = text[begin:end]
            tail = ''
            if isinstance(value, yaml.SequenceNode) and not value.flow_style:
                tail = '\n' + replaced[replaced.rfind('\n') + 1:]
            edits.append((begin, end, f': {listed}{tail}'))
        else:
            last = parameters.value[-1][1].end_mark.index
            line_end = text.find('\n', last)
            at = len(text) if line_end < 0 else line_end + 1
            prefix = '' if at == 0 or text[at - 1] == '\n' else '\n'
            edits.append((at, at, f'{prefix}{" " * indent}{name}: {listed}\n'))
    for begin, end, replacement in sorted(edits, reverse=True):
        text = text[:begin] + replacement + text[end:]
    return ''.join(f'# {line}\n' if line else '#\n' for line in header) + text


def check_calibrated_text(original: str, calibrated: str, path: str, updates: dict) -> None:
    """Check that ``calibrated`` holds ``updates`` and, for every other key, ``original``'s."""
    before = yaml.safe_load(original)
    after = yaml.safe_load(calibrated)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', UnknownParameterWarning)
        CableRobot.from_parameters(_section(after), source=path)
    old, new = _section(before), _section(after)
    for key in set(old) | set(new):
        if key in updates:
            written = np.asarray(new[key], dtype=float)
            if written.size != np.size(updates[key]) or not np.allclose(
                    written, np.ravel(updates[key]), rtol=0.0, atol=1e-7):
                raise CalibrationError(f'{path}: {key} was not written back correctly')
        elif old.get(key) != new.get(key):
            raise CalibrationError(f'{path}: writing the calibration changed {key}')


def _section(document) -> dict:
    sections = document
    section = sections.get('/**', next(iter(sections.values())) if len(sections) == 1 else None)
    return section['ros__parameters']


def read_text(path: str) -> str:
    """Return a robot file's text (the same checks as CableRobot.from_yaml's reading)."""
    read_yaml(path)
    with open(path, encoding='utf-8') as stream:
        return stream.read()
