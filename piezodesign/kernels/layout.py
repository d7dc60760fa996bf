"""Every parameter and state layout of the compiled kernels, each declared once.

A layout is written down here as module-level integer offsets (``SMC_LAMBDA``) and, where
a part has a length only known at run time (the number of operators, of centres), a small
compiled function that returns the start of each part from those lengths
(:func:`hyst_blocks`).  Three kinds of reader use the same declaration:

* the kernels index their arrays with the constants (numba reads module-level integers
  as compile-time constants, so ``p[SMC_LAMBDA]`` costs what ``p[0]`` costs) and call the
  offset functions;
* the packers (:meth:`PrandtlIshlinskii.pack <piezodesign.hysteresis.model.PrandtlIshlinskii.pack>`,
  the controllers' ``setup``) fill arrays through a :class:`Layout` by field name (the
  layouts: :func:`hysteresis_layouts`, :func:`controller_layouts`, :func:`smc_layouts`,
  :func:`pid_layouts`, built from the offsets below);
* anything that reads an array back (a controller's weights, the tests) unpacks it by
  name through the same :class:`Layout`.

Layouts (offsets relative to the start of the part they describe):

hysteresis model ``hp``
    ``[n, m, offset, rate_gain, rate_max, rate_tau, r (n), w (n), d (m), g (m), d' (m), g' (m)]``
    with ``d', g'`` the inverse dead-zone part.
hysteresis state ``hs``
    ``[p (n), last input, filtered input rate]``.
controller parameters ``p``
    ``[size_x, size_y, hp_x, hp_y, dt, own...]``; ``own`` is the controller's part.
controller state ``s``
    ``[hs_x, hs_y, own...]``.
sliding-mode own part
    ``[L_m, L_c, L_k, L_co, axis x, axis y]`` (one Gaussian count per sub-network m, c, k, co;
    ``N = L_m + L_c + L_k + L_co``), an axis block holding the scalars of :data:`SMC_SCALARS`,
    ``K (4)``, widths (4), grid spacings (4), recurrence ratios (4), centres ``(N)``,
    sub-network after sub-network, reference weights ``W* (N + 4)`` (per sub-network the bias,
    then its ``L_k`` Gaussians) and the Lyapunov mass and the resonance filter's
    coefficients (5); its state ``[axis x, axis y, work]``, an axis holding last position,
    velocity estimate, started flag, adaptation hold, the scaled form of the weights
    (re-sum countdown, scales (4), running sums (3 x 4), scaled weights ``(N + 4)``)
    and the resonance filter's state (4); the work area is the step's scratch
    (:func:`smc_work_blocks`: activations ``(N)``, network inputs (4), active windows (8)).
    Where sub-network ``k`` starts in the centres / activations and in the weights:
    :func:`smc_net_offsets`.
PD/PI own part
    ``[v_min, v_max, anti_windup, dv_max, travel, axis x, axis y]``, an axis ``[kp, ki T, a, b,
    c1, c2, filter (5), coupling filter (5)]`` (``c1, c2``: the identified coupling the
    feedforward compensates, of the other axis' position through the coupling filter); its state ``[axis x, axis y, started, scratch x (m_x), scratch y (m_y)]``,
    an axis ``[I, D, e_prev, v_prev, filter state (4), coupling filter state (4)]``.
resonance filter
    ``[b0, b1, b2, a1, a2]`` (the identity is ``[1, 0, 0, 0, 0]``); its state ``[x1, x2, y1, y2]``.
guard (the runtime's safety layer, :mod:`piezodesign.kernels.guard`)
    parameters ``[the scalars of GUARD_SCALARS, controller parameters...]``; state
    ``[the slots of GUARD_STATE, filter copy (4), scratch x (m_x), scratch y (m_y), controller state...]``,
    the controller's state starting at ``p[GUARD_STATE_OFFSET]``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from piezodesign.errors import ModelError



# ================================================================ the offsets
# ---- a packed hysteresis model (PrandtlIshlinskii.pack)
HYST_N = 0            # number of play operators n
HYST_M = 1            # number of dead-zone operators m
HYST_OFFSET = 2       # output offset
HYST_RATE_GAIN = 3    # rate dependence a (s/V); 0 for a rate-independent model
HYST_RATE_MAX = 4     # rate above which the weights stop changing (V/s)
HYST_RATE_TAU = 5     # time constant of the input-rate filter (s)
HYST_THRESHOLDS = 6   # thresholds r (n); the blocks of hyst_blocks follow


@njit(cache=True)
def hyst_blocks(n, m):
    """Start of each block of a packed hysteresis model after the thresholds.

    Parameters
    ----------
    n : int
        Number of play operators.
    m : int
        Number of dead-zone operators.

    Returns
    -------
    weights, deadzone_thresholds, deadzone_weights, inverse_deadzone_thresholds, inverse_deadzone_weights, size : int
        Offsets of the weights ``w`` (n), dead-zone thresholds ``d`` and weights ``g``
        (m each), inverse dead-zone thresholds ``d'`` and weights ``g'`` (m each), and
        the length of the packed array.
    """
    w = HYST_THRESHOLDS + n
    d = w + n
    g = d + m
    d_inv = g + m
    g_inv = d_inv + m
    return w, d, g, d_inv, g_inv, g_inv + m


# ---- the state of a hysteresis model
HS_PLAY = 0           # play-operator outputs p (n)


@njit(cache=True)
def hyst_state_slots(n):
    """Slots of the state of a hysteresis model with ``n`` play operators.

    Parameters
    ----------
    n : int
        Number of play operators.

    Returns
    -------
    last_input, input_rate, size : int
        Offset of the last input (V), of the filtered input rate (V/s), and the length of
        the state array.
    """
    return HS_PLAY + n, HS_PLAY + n + 1, HS_PLAY + n + 2


# ---- the simulated stage's state (Stage.continuous_matrices): [x, x_dot, y, y_dot]
PLANT_X = 0           # position of axis x (um)
PLANT_Y = 2           # position of axis y (um)
PLANT_SIZE = 4


# ---- every controller: the two packed models, then the controller's part
CTRL_SIZE_X = 0       # length of the packed model of axis x
CTRL_SIZE_Y = 1       # length of the packed model of axis y
CTRL_MODEL_X = 2      # the packed model of axis x starts here; the y model follows
CTRL_DT = 0           # relative to the controller's part: the control period (s)
CTRL_OWN = 1          # relative to the controller's part: where its own parameters start
CTRL_STATE_X = 0      # the state of the x model starts here; the y state follows


@njit(cache=True)
def controller_blocks(size_x, size_y):
    """Where the y model and the controller's part start in a controller parameter array.

    Parameters
    ----------
    size_x, size_y : int
        Lengths of the packed hysteresis models of the two axes.

    Returns
    -------
    model_y, part : int
        Offset of the packed y model and of the controller's part (its first slot,
        ``part + CTRL_DT``, is the control period; its own parameters start at
        ``part + CTRL_OWN``).
    """
    model_y = CTRL_MODEL_X + size_x
    return model_y, model_y + size_y


@njit(cache=True)
def controller_state_blocks(state_x, state_y):
    """Where the y model's state and the controller's own state start.

    Parameters
    ----------
    state_x, state_y : int
        Lengths of the states of the two hysteresis models.

    Returns
    -------
    model_y, own : int
        Offsets of the y model's state and of the controller's own state.
    """
    model_y = CTRL_STATE_X + state_x
    return model_y, model_y + state_y


# ---- the resonance filter (a biquad on the feedback signal), relative to its block
FILT_B0 = 0           # y = b0 x + b1 x[-1] + b2 x[-2] - a1 y[-1] - a2 y[-2]
FILT_B1 = 1
FILT_B2 = 2
FILT_A1 = 3
FILT_A2 = 4
FILT_SIZE = 5
FILT_S_X1 = 0         # relative to its state: the last two inputs, then the last two outputs
FILT_S_X2 = 1
FILT_S_Y1 = 2
FILT_S_Y2 = 3
FILT_S_SIZE = 4


# ---- the sliding-mode controller's own part (relative to its start)
SMC_N_CENTRES = 0     # the Gaussian counts L_m, L_c, L_k, L_co, one per sub-network (4):
SMC_COUNT_M = 0       # relative to SMC_N_CENTRES: the mass (m) sub-network's count ...
SMC_COUNT_C = 1       # ... the velocity (c) one's
SMC_COUNT_K = 2       # ... the position (k) one's
SMC_COUNT_CO = 3      # ... the coupling (co) one's
SMC_AXES = 4          # the block of axis x starts here; the block of axis y follows
# one axis block: scalars (SMC_SCALARS, in this order), then the arrays
SMC_LAMBDA = 0
SMC_ETA1 = 1
SMC_ETA2 = 2
SMC_BOUNDARY_LAYER = 3
SMC_USE_RBF = 4
SMC_USE_MODEL = 5
SMC_VELOCITY_FILTER = 6
SMC_SIGMA_MOD = 7
SMC_W_MAX = 8
SMC_FREEZE = 9
SMC_V_MIN = 10
SMC_V_MAX = 11
SMC_A_M = 12
SMC_A_C = 13
SMC_A_K = 14
SMC_C1 = 15
SMC_C2 = 16
SMC_TRAVEL = 17
SMC_GAMMA_BIAS = 18
SMC_REFERENCE_INPUTS = 19
SMC_W_RADIUS = 20     # radius of the ball around W* the weights are projected onto (um); 1e300: none
#: The scalar fields of an axis block, by name, at their offsets.
SMC_SCALARS = {
    "lambda_per_s": SMC_LAMBDA, "eta1_s": SMC_ETA1, "eta2_um": SMC_ETA2,
    "boundary_layer_um_per_s": SMC_BOUNDARY_LAYER, "use_rbf": SMC_USE_RBF,
    "use_model": SMC_USE_MODEL, "velocity_filter_s": SMC_VELOCITY_FILTER,
    "sigma_mod_per_s": SMC_SIGMA_MOD, "w_max_um": SMC_W_MAX,
    "freeze_on_saturation": SMC_FREEZE, "v_min_V": SMC_V_MIN, "v_max_V": SMC_V_MAX,
    "a_m_s2": SMC_A_M, "a_c_s": SMC_A_C, "a_k": SMC_A_K, "c1": SMC_C1, "c2": SMC_C2,
    "travel_um": SMC_TRAVEL, "gamma_bias": SMC_GAMMA_BIAS,
    "reference_inputs": SMC_REFERENCE_INPUTS, "w_radius_um": SMC_W_RADIUS,
}
SMC_K = 21            # adaptation gains K (4), one per sub-network m, c, k, co
SMC_WIDTHS = 25       # Gaussian widths (4)
SMC_SPACINGS = 29     # grid spacing of each sub-network's centres (4), 0: not a uniform grid (kernels/rbf.py)
SMC_RATIOS = 33       # the activations' recurrence ratio exp(-h^2 / width^2) (4), 0 with spacing 0
SMC_CENTRES = 37      # centres (N = L_m + L_c + L_k + L_co), sub-network after sub-network


def smc_counts(L):
    """The four Gaussian counts ``(L_m, L_c, L_k, L_co)`` from one count or four.

    Parameters
    ----------
    L : int or sequence of 4 int
        One count for all four sub-networks, or one per sub-network m, c, k, co.

    Returns
    -------
    tuple of 4 int
        The counts, each > 0 (the form the layout functions and kernels take).

    Raises
    ------
    ModelError
        When ``L`` is not one positive integer or four.
    """
    if np.ndim(L) == 0:
        L = (L,) * 4
    L = tuple(L)
    if len(L) != 4:
        raise ValueError(f"Gaussian counts: expected one count or four (m, c, k, co), got {len(L)}")
    out = []
    for v in L:
        if isinstance(v, (bool, np.bool_)) or int(v) != v or int(v) < 1:
            raise ModelError(f"Gaussian counts must be positive integers, got {L!r}")
        out.append(int(v))
    return tuple(out)


@njit(cache=True)
def smc_read_counts(p, at):
    """The four Gaussian counts held at ``p[at:at + 4]`` (:data:`SMC_N_CENTRES` of the own part).

    Parameters
    ----------
    p : ndarray
        A parameter vector.
    at : int
        Offset of the counts.

    Returns
    -------
    tuple of 4 int
    """
    return (int(p[at + SMC_COUNT_M]), int(p[at + SMC_COUNT_C]), int(p[at + SMC_COUNT_K]), int(p[at + SMC_COUNT_CO]))


@njit(cache=True)
def smc_net_offsets(L, k):
    """Where sub-network ``k`` starts among the centres (and activations) and among the weights.

    Parameters
    ----------
    L : tuple of 4 int
        The Gaussian counts (:func:`smc_counts`).
    k : int
        The sub-network (0 m, 1 c, 2 k, 3 co).

    Returns
    -------
    centres, weights : int
        Offset of its first centre relative to :data:`SMC_CENTRES` (and of its first activation
        relative to :data:`SMC_WORK_ACTIVATIONS`), and of its bias relative to the start of
        ``W*`` / the scaled weights (its ``L_k + 1`` weights, bias first).
    """
    c = 0
    for j in range(k):
        c += L[j]
    return c, c + k


@njit(cache=True)
def _n_gaussians(L):
    return L[0] + L[1] + L[2] + L[3]


@njit(cache=True)
def smc_axis_blocks(L):
    """The parts of an SMC axis block after the centres, and the size of an axis' state.

    Parameters
    ----------
    L : tuple of 4 int
        The Gaussian counts per sub-network m, c, k, co (:func:`smc_counts`).

    Returns
    -------
    reference_weights, lyapunov_mass, size, state_size : int
        Offsets of the reference weights ``W*`` (N + 4) and of the Lyapunov mass
        ``m/k`` (s^2), the length of the parameter block, and the length of one axis'
        state (:data:`SMC_S_LAST_Y` onwards).
    """
    n = _n_gaussians(L)
    ws = SMC_CENTRES + n
    mass = ws + n + 4
    return ws, mass, mass + 1 + 3 * FILT_SIZE, SMC_S_SCALED_WEIGHTS + n + 4 + 3 * FILT_S_SIZE


@njit(cache=True)
def smc_filter_blocks(L):
    """Where the resonance filter's coefficients and state sit in an SMC axis block and axis state.

    Parameters
    ----------
    L : tuple of 4 int
        The Gaussian counts per sub-network (:func:`smc_counts`).

    Returns
    -------
    params, state : int
        Offsets of the filter coefficients (:data:`FILT_SIZE`, after the Lyapunov mass) and of
        its state (:data:`FILT_S_SIZE`, after the weights).
    """
    mass = smc_axis_blocks(L)[1]
    return mass + 1, SMC_S_SCALED_WEIGHTS + _n_gaussians(L) + 4


@njit(cache=True)
def smc_work_blocks(L):
    """Where the sliding-mode step's work area sits in the sliding-mode own state, and its parts.

    Parameters
    ----------
    L : tuple of 4 int
        The Gaussian counts per sub-network (:func:`smc_counts`).

    Returns
    -------
    start, inputs, windows, size : int
        Offset of the work area in the own state (after the two axes' states); offsets in it
        of the four network inputs and of the active windows (per sub-network the first
        active Gaussian (4), then one past the last (4), held as floats); and its length
        (activations at :data:`SMC_WORK_ACTIVATIONS` ``(N)``, inputs (4), windows (8)).
    """
    start = SMC_S_AXES + 2 * smc_axis_blocks(L)[3]
    inputs = SMC_WORK_ACTIVATIONS + _n_gaussians(L)
    return start, inputs, inputs + 4, inputs + 12


@njit(cache=True)
def smc_coupling_filter_blocks(L):
    """Where the coupling input's low-pass sits in an SMC axis block and axis state (at their ends).

    Parameters
    ----------
    L : tuple of 4 int
        The Gaussian counts per sub-network (:func:`smc_counts`).

    Returns
    -------
    params, state : int
        Offsets of the low-pass coefficients (:data:`FILT_SIZE`, after the resonance filter's)
        and of its state (:data:`FILT_S_SIZE`, after the resonance filter's state).
    """
    fp, fs = smc_filter_blocks(L)
    return fp + FILT_SIZE, fs + FILT_S_SIZE


@njit(cache=True)
def smc_velocity_input_filter_blocks(L):
    """Where the velocity input's low-pass sits in an SMC axis block and axis state (at their ends).

    Parameters
    ----------
    L : tuple of 4 int
        The Gaussian counts per sub-network (:func:`smc_counts`).

    Returns
    -------
    params, state : int
        Offsets of the low-pass coefficients (:data:`FILT_SIZE`, after the coupling input's)
        and of its state (:data:`FILT_S_SIZE`, after the coupling input's state).
    """
    cp, cs = smc_coupling_filter_blocks(L)
    return cp + FILT_SIZE, cs + FILT_S_SIZE


SMC_S_AXES = 0        # the state of axis x starts here; the state of axis y follows; then the work area
# The work area after the two axes' states (its parts: smc_work_blocks): what one sample of the
# step writes and reads back within the same sample, shared by the two axes, so that the step
# allocates no array.  Nothing in it carries from one sample to the next.
SMC_WORK_ACTIVATIONS = 0    # relative to the work area: the activations (N), sub-network k's Gaussian j at smc_net_offsets(L, k)[0] + j
SMC_S_LAST_Y = 0      # relative to an axis' state: last measured position (um)
SMC_S_VELOCITY = 1    # velocity estimate (um/s)
SMC_S_STARTED = 2     # 0 before the first sample, then 1
SMC_S_HOLD = 3        # 1: adaptation held this sample (set by the guard, kernels/guard.py)
# The network weights are held in a scaled form (kernels/smc.py): per sub-network k, the bias
# weight W_0 as it is and each Gaussian's weight as V_j with W_j = a_k V_j + (1 - a_k) W*_j,
# with running sums that make the norms, the projection and the Lyapunov function O(1).
# Read and write them only through kernels.smc.smc_axis_weights / smc_set_axis_weights.
SMC_S_RESUM = 4       # steps left before the scaled form is folded back (a_k = 1) and re-summed; <= 0: now
SMC_S_SCALES = 5      # the scale a_k of each sub-network (4)
SMC_S_DEV_SQ = 9      # sum_j (V_j - W*_j)^2 over the Gaussians, per sub-network (4)
SMC_S_REF_DEV = 13    # sum_j W*_j (V_j - W*_j) over the Gaussians, per sub-network (4)
SMC_S_REF_SQ = 17     # sum_j W*_j^2 over the Gaussians, per sub-network (4)
SMC_S_SCALED_WEIGHTS = 21   # [W_0, V_1 .. V_L_k] (N + 4), sub-network after sub-network
SMC_W_BIAS = 0        # relative to one sub-network's L_k + 1 weights (W*, the scaled weights): the bias ...
SMC_W_GAUSSIANS = 1   # ... then the Gaussians' L_k


# ---- the PD/PI controller's own part (relative to its start)
PID_V_MIN = 0         # amplifier range (V)
PID_V_MAX = 1
PID_ANTI_WINDUP = 2   # 1: clamp the integrator while the voltage saturates
PID_DV_MAX = 3        # largest voltage change per period (V)
PID_TRAVEL = 4        # travel (um), the coupling's length scale
PID_AXES = 5          # the block of axis x starts here; the block of axis y follows
PID_KP = 0            # relative to an axis block: kp
PID_KIT = 1           # ki T
PID_A = 2             # derivative filter pole a
PID_B = 3             # derivative gain b
PID_C1 = 4            # coupling compensation: C(x_j) = travel (c1 s + c2 s^2), s = x_j / travel
PID_C2 = 5
PID_FILTER = 6        # the resonance filter's coefficients (FILT_SIZE), on the error
PID_COUPLING_FILTER = 6 + FILT_SIZE   # a low-pass (FILT_SIZE) on the other axis' position the coupling reads
PID_DAMPING = 6 + 2 * FILT_SIZE       # the damping loop's coefficients (FILT_SIZE), on the measured position
PID_AXIS_SIZE = 6 + 3 * FILT_SIZE
PID_S_AXES = 0        # the state of axis x starts here; the state of axis y follows
PID_S_INTEGRAL = 0    # relative to an axis' state: integrator I (um)
PID_S_DERIVATIVE = 1  # filtered derivative D (um)
PID_S_ERROR = 2       # previous error (um)
PID_S_VOLTAGE = 3     # previous voltage (V)
PID_S_FILTER = 4      # the resonance filter's state (FILT_S_SIZE)
PID_S_COUPLING_FILTER = 4 + FILT_S_SIZE   # the coupling input's low-pass state (FILT_S_SIZE)
PID_S_DAMPING = 4 + 2 * FILT_S_SIZE   # the damping loop's state (FILT_S_SIZE)
PID_S_AXIS_SIZE = 4 + 3 * FILT_S_SIZE
PID_S_STARTED = PID_S_AXES + 2 * PID_S_AXIS_SIZE   # after both axes: 0 before the first sample, then 1
PID_S_SCRATCH = PID_S_STARTED + 1     # copies of the x then y model states (m_x + m_y)


# ================================================================ named access
class Layout:
    """The named fields of one flat float array, for packing and reading back by name.

    Parameters
    ----------
    name : str
        What the array holds, for messages.
    fields : sequence of (str, int, int or None)
        Name, offset and length of each field; length ``None`` marks a scalar.  The
        fields must tile the array: each starts where the previous one ends.

    Raises
    ------
    ModelError
        When the fields leave a gap or overlap.
    """

    def __init__(self, name, fields):
        self.name = name
        self.fields = tuple((str(f), int(start), None if n is None else int(n)) for f, start, n in fields)
        end = 0
        for f, start, n in self.fields:
            if start != end:
                raise ModelError(f"{name}: field {f!r} starts at {start}, expected {end}")
            end = start + (1 if n is None else n)
        self.size = end
        self._by_name = {f: (start, n) for f, start, n in self.fields}

    @property
    def names(self):
        """The field names, in array order.

        Returns
        -------
        tuple of str
        """
        return tuple(f for f, _, _ in self.fields)

    def slot(self, name):
        """Where field ``name`` lives.

        Parameters
        ----------
        name : str

        Returns
        -------
        int or slice
            The offset of a scalar, the slice of an array field.

        Raises
        ------
        KeyError
            When the layout has no such field.
        """
        start, n = self._by_name[name]
        return start if n is None else slice(start, start + n)

    def pack(self, **values):
        """A new float array with every field set by name.

        Parameters
        ----------
        **values : float or array_like
            One value per field: a number for a scalar, an array (flattened) of the
            field's length for an array field.

        Returns
        -------
        ndarray, shape (size,)

        Raises
        ------
        ModelError
            When a field is missing or unknown, or an array has the wrong length.
        """
        unknown = sorted(set(values) - set(self._by_name))
        if unknown:
            raise ModelError(f"{self.name}: unknown field {unknown[0]!r}")
        a = np.empty(self.size)
        for f, start, n in self.fields:
            if f not in values:
                raise ModelError(f"{self.name}: missing field {f!r}")
            if n is None:
                a[start] = values[f]
            else:
                v = np.asarray(values[f], dtype=float).ravel()
                if v.size != n:
                    raise ModelError(f"{self.name}: field {f!r} needs {n} values, got {v.size}")
                a[start:start + n] = v
        return a

    def unpack(self, a):
        """Every field of array ``a`` by name.

        Parameters
        ----------
        a : array_like, shape (size,)

        Returns
        -------
        dict
            A float per scalar field, a copy of the values per array field.

        Raises
        ------
        ModelError
            When ``a`` does not have the layout's length.
        """
        a = np.asarray(a, dtype=float)
        if a.shape != (self.size,):
            raise ModelError(f"{self.name}: expected {self.size} values, got shape {a.shape}")
        return {f: float(a[start]) if n is None else a[start:start + n].copy()
                for f, start, n in self.fields}


class HysteresisLayouts(NamedTuple):
    """The layouts of one hysteresis model's arrays.

    Parameters
    ----------
    params : Layout
        The packed model.
    state : Layout
        Its state.
    """

    params: Layout
    state: Layout


class ControllerLayouts(NamedTuple):
    """The layouts of a controller's two arrays (the parts every controller shares).

    Parameters
    ----------
    params : Layout
        The parameter array: models, control period, own part.
    state : Layout
        The state array: model states, own part.
    """

    params: Layout
    state: Layout


class AxisLayouts(NamedTuple):
    """The layouts of a controller's own part, made of one block per axis.

    Parameters
    ----------
    params : Layout
        The own parameters.
    axis : Layout
        One axis block of them.
    state : Layout
        The own state.
    axis_state : Layout
        One axis block of it.
    """

    params: Layout
    axis: Layout
    state: Layout
    axis_state: Layout


def hysteresis_layouts(n, m):
    """The layouts of a packed hysteresis model with ``n`` play and ``m`` dead-zone operators.

    Parameters
    ----------
    n, m : int
        Numbers of play and of dead-zone operators.

    Returns
    -------
    HysteresisLayouts
    """
    w, d, g, d_inv, g_inv, _ = hyst_blocks(n, m)
    last, rate, _ = hyst_state_slots(n)
    return HysteresisLayouts(
        Layout("packed hysteresis model", [
            ("n_operators", HYST_N, None), ("n_deadzones", HYST_M, None), ("offset", HYST_OFFSET, None),
            ("rate_gain_s_per_V", HYST_RATE_GAIN, None), ("rate_max_V_per_s", HYST_RATE_MAX, None),
            ("rate_time_constant_s", HYST_RATE_TAU, None), ("thresholds", HYST_THRESHOLDS, n),
            ("weights", w, n), ("deadzone_thresholds", d, m), ("deadzone_weights", g, m),
            ("inverse_deadzone_thresholds", d_inv, m), ("inverse_deadzone_weights", g_inv, m)]),
        Layout("hysteresis state", [("play", HS_PLAY, n), ("last_input_V", last, None),
                                    ("input_rate_V_per_s", rate, None)]))


def controller_layouts(model_sizes, state_sizes, own_sizes):
    """The layouts of a controller's parameter and state arrays.

    Parameters
    ----------
    model_sizes : (int, int)
        Lengths of the two packed hysteresis models (x, y).
    state_sizes : (int, int)
        Lengths of their states.
    own_sizes : (int, int)
        Lengths of the controller's own parameters and own state.

    Returns
    -------
    ControllerLayouts
    """
    model_y, part = controller_blocks(*model_sizes)
    state_y, own = controller_state_blocks(*state_sizes)
    return ControllerLayouts(
        Layout("controller parameters", [
            ("model_x_size", CTRL_SIZE_X, None), ("model_y_size", CTRL_SIZE_Y, None),
            ("model_x", CTRL_MODEL_X, model_sizes[0]), ("model_y", model_y, model_sizes[1]),
            ("dt_s", part + CTRL_DT, None), ("own", part + CTRL_OWN, own_sizes[0])]),
        Layout("controller state", [("model_x", CTRL_STATE_X, state_sizes[0]),
                                    ("model_y", state_y, state_sizes[1]), ("own", own, own_sizes[1])]))


def _two_axes(start, size):
    """Fields ``axis_x`` and ``axis_y`` of ``size`` values each, from ``start``."""
    return [(f"axis_{a}", start + i * size, size) for i, a in enumerate("xy")]


def smc_layouts(L):
    """The layouts of the sliding-mode controller's own part, for ``L`` Gaussians per sub-network.

    Parameters
    ----------
    L : int or sequence of 4 int
        Gaussians per sub-network: one count for all four, or one per sub-network m, c, k, co.

    Returns
    -------
    AxisLayouts
    """
    L = smc_counts(L)
    n = sum(L)
    ws, mass, pb, sb = smc_axis_blocks(L)
    fp, fs = smc_filter_blocks(L)
    cp, cs = smc_coupling_filter_blocks(L)
    vp, vs = smc_velocity_input_filter_blocks(L)
    work, _, _, work_size = smc_work_blocks(L)
    scalars = sorted(SMC_SCALARS.items(), key=lambda kv: kv[1])
    return AxisLayouts(
        Layout("sliding-mode parameters", [("n_centres", SMC_N_CENTRES, 4)] + _two_axes(SMC_AXES, pb)),
        Layout("sliding-mode axis parameters", [(f, k, None) for f, k in scalars] + [
            ("K", SMC_K, 4), ("widths", SMC_WIDTHS, 4), ("spacings", SMC_SPACINGS, 4),
            ("ratios", SMC_RATIOS, 4), ("centres", SMC_CENTRES, n),
            ("reference_weights", ws, n + 4), ("lyapunov_mass_s2", mass, None),
            ("filter", fp, FILT_SIZE), ("coupling_filter", cp, FILT_SIZE),
            ("velocity_input_filter", vp, FILT_SIZE)]),
        Layout("sliding-mode state", _two_axes(SMC_S_AXES, sb) + [("work", work, work_size)]),
        Layout("sliding-mode axis state", [
            ("last_position_um", SMC_S_LAST_Y, None), ("velocity_um_per_s", SMC_S_VELOCITY, None),
            ("started", SMC_S_STARTED, None), ("adaptation_hold", SMC_S_HOLD, None),
            ("resum_countdown", SMC_S_RESUM, None), ("scales", SMC_S_SCALES, 4),
            ("deviation_sq_sums_um2", SMC_S_DEV_SQ, 4), ("reference_deviation_sums_um2", SMC_S_REF_DEV, 4),
            ("reference_sq_sums_um2", SMC_S_REF_SQ, 4),
            ("scaled_weights", SMC_S_SCALED_WEIGHTS, n + 4), ("filter", fs, FILT_S_SIZE),
            ("coupling_filter", cs, FILT_S_SIZE), ("velocity_input_filter", vs, FILT_S_SIZE)]))


def pid_layouts(state_sizes):
    """The layouts of the PD/PI controller's own part.

    Parameters
    ----------
    state_sizes : (int, int)
        Lengths of the two hysteresis states (the scratch copies in the own state).

    Returns
    -------
    AxisLayouts
    """
    return AxisLayouts(
        Layout("PD/PI parameters", [
            ("v_min_V", PID_V_MIN, None), ("v_max_V", PID_V_MAX, None),
            ("anti_windup", PID_ANTI_WINDUP, None), ("dv_max_V", PID_DV_MAX, None),
            ("travel_um", PID_TRAVEL, None)]
            + _two_axes(PID_AXES, PID_AXIS_SIZE)),
        Layout("PD/PI axis parameters", [("kp", PID_KP, None), ("kiT", PID_KIT, None),
                                         ("a", PID_A, None), ("b", PID_B, None),
                                         ("c1", PID_C1, None), ("c2", PID_C2, None),
                                         ("filter", PID_FILTER, FILT_SIZE),
                                         ("coupling_filter", PID_COUPLING_FILTER, FILT_SIZE),
                                         ("damping", PID_DAMPING, FILT_SIZE)]),
        Layout("PD/PI state", _two_axes(PID_S_AXES, PID_S_AXIS_SIZE) + [
            ("started", PID_S_STARTED, None), ("scratch_x", PID_S_SCRATCH, state_sizes[0]),
            ("scratch_y", PID_S_SCRATCH + state_sizes[0], state_sizes[1])]),
        Layout("PD/PI axis state", [
            ("integral_um", PID_S_INTEGRAL, None), ("derivative_um", PID_S_DERIVATIVE, None),
            ("error_um", PID_S_ERROR, None), ("voltage_V", PID_S_VOLTAGE, None),
            ("filter", PID_S_FILTER, FILT_S_SIZE),
            ("coupling_filter", PID_S_COUPLING_FILTER, FILT_S_SIZE),
            ("damping", PID_S_DAMPING, FILT_S_SIZE)]))


# ---- the guard around a controller step (kernels/guard.py): its parameters, then the controller's
GUARD_KIND = 0            # which controller kernel: GUARD_KIND_* below
GUARD_V_MIN = 1           # output range (V)
GUARD_V_MAX = 2
GUARD_DV_MAX = 3          # largest output change per sample (V)
GUARD_Y_MIN = 4           # a measurement outside [Y_MIN, Y_MAX] (um) is invalid
GUARD_Y_MAX = 5
GUARD_REF_MIN = 6         # a reference position outside [REF_MIN, REF_MAX] (um) is refused
GUARD_REF_MAX = 7
GUARD_BURST_MAX = 8       # more consecutive invalid samples than this latch the fault
GUARD_V_SAFE = 9          # voltage the output ramps to once the fault latches (V)
GUARD_RAMP = 10           # ramp step towards GUARD_V_SAFE per sample (V)
GUARD_FROZEN_SAMPLES = 11  # a sensor repeating its value this many samples ... (0: no check)
GUARD_FROZEN_TOL = 12     # ... within this band (um) ...
GUARD_FROZEN_DV = 13      # ... while the output moved this much (V, summed |dv|) is frozen
GUARD_FREEZE_ON_SAT = 14  # 1: hold the adaptation the sample after the output saturated
GUARD_STATE_OFFSET = 15   # where the controller's state starts in the guarded state
GUARD_SIZE = 16           # the controller's parameters start here
GUARD_KIND_FEEDFORWARD = 0
GUARD_KIND_SMC = 1
GUARD_KIND_PID = 2
#: The guard's parameters, by name, at their offsets.
GUARD_SCALARS = {
    "kind": GUARD_KIND, "v_min_V": GUARD_V_MIN, "v_max_V": GUARD_V_MAX, "dv_max_V": GUARD_DV_MAX,
    "y_min_um": GUARD_Y_MIN, "y_max_um": GUARD_Y_MAX, "ref_min_um": GUARD_REF_MIN,
    "ref_max_um": GUARD_REF_MAX, "burst_max_samples": GUARD_BURST_MAX, "v_safe_V": GUARD_V_SAFE,
    "ramp_V": GUARD_RAMP, "frozen_samples": GUARD_FROZEN_SAMPLES, "frozen_tol_um": GUARD_FROZEN_TOL,
    "frozen_dv_V": GUARD_FROZEN_DV, "freeze_on_saturation": GUARD_FREEZE_ON_SAT,
    "state_offset": GUARD_STATE_OFFSET,
}
# its state
GS_V_X = 0                # the last output (V), x and y
GS_V_Y = 1
GS_MEAS_FAULT = 2         # 1: this sample's measurement was invalid
GS_REF_FAULT = 3          # 1: this sample's reference was refused
GS_LATCHED = 4            # 1: fault latched, output ramping to the safe voltage
GS_FROZEN = 5             # 1: a frozen sensor was detected (latches the fault)
GS_SATURATED = 6          # 1: the last output was clamped or slew-limited
GS_CTRL_FAULT = 7         # 1: the controller returned a non-finite voltage (latches the fault)
GS_USER_HOLD = 8          # 1: adaptation frozen by the user
GS_BAD_RUN = 9            # consecutive invalid measurements
GS_GAP = 10               # samples since the controller last stepped
GS_STEPS = 11             # samples stepped in all
GS_FAULTS = 12            # invalid measurements in all
GS_SAT_COUNT = 13         # saturated samples in all
GS_FZ_RUN_X = 14          # frozen-sensor check: samples the value has repeated, x and y
GS_FZ_RUN_Y = 15
GS_FZ_Y_X = 16            # the value repeated (um)
GS_FZ_Y_Y = 17
GS_FZ_MOVE_X = 18         # summed |dv| of the output meanwhile (V)
GS_FZ_MOVE_Y = 19
GS_FILTER_COPY = 20       # a PD/PI axis' resonance-filter state, copied to read its next error (FILT_S_SIZE)
GS_SCRATCH = GS_FILTER_COPY + FILT_S_SIZE   # copies of the two hysteresis states (m_x + m_y), then the controller's state
#: The guard's state slots, by name, at their offsets.
GUARD_STATE = {
    "v_x_V": GS_V_X, "v_y_V": GS_V_Y, "measurement_fault": GS_MEAS_FAULT,
    "reference_fault": GS_REF_FAULT, "latched": GS_LATCHED, "frozen_sensor": GS_FROZEN,
    "saturated": GS_SATURATED, "controller_fault": GS_CTRL_FAULT, "adaptation_frozen": GS_USER_HOLD,
    "bad_run": GS_BAD_RUN, "gap": GS_GAP, "steps": GS_STEPS, "faults": GS_FAULTS,
    "saturated_steps": GS_SAT_COUNT, "frozen_run_x": GS_FZ_RUN_X, "frozen_run_y": GS_FZ_RUN_Y,
    "frozen_value_x_um": GS_FZ_Y_X, "frozen_value_y_um": GS_FZ_Y_Y,
    "frozen_move_x_V": GS_FZ_MOVE_X, "frozen_move_y_V": GS_FZ_MOVE_Y,
}
GUARD_LOG = 4             # the guard's log: measurement fault, reference fault, latched, saturated
# the runtime's output array (kernels.guard.runtime_step): the two voltages, then the guard's log
GUARD_OUT_VOLTS = 0
GUARD_OUT_LOG = 2


def guard_layouts(state_sizes, controller_sizes):
    """The layouts of a guarded controller's parameter and state arrays.

    Parameters
    ----------
    state_sizes : (int, int)
        Lengths of the two hysteresis states (the scratch copies).
    controller_sizes : (int, int)
        Lengths of the controller's parameter and state arrays.

    Returns
    -------
    ControllerLayouts
        ``params``: the guard's scalars, then ``controller``; ``state``: the guard's slots,
        the filter copy, the scratch copies, then ``controller``.
    """
    scalars = sorted(GUARD_SCALARS.items(), key=lambda kv: kv[1])
    slots = sorted(GUARD_STATE.items(), key=lambda kv: kv[1])
    scratch = GS_SCRATCH + state_sizes[0] + state_sizes[1]
    return ControllerLayouts(
        Layout("guard parameters", [(f, k, None) for f, k in scalars]
               + [("controller", GUARD_SIZE, controller_sizes[0])]),
        Layout("guard state", [(f, k, None) for f, k in slots] + [
            ("filter_copy", GS_FILTER_COPY, FILT_S_SIZE), ("scratch_x", GS_SCRATCH, state_sizes[0]),
            ("scratch_y", GS_SCRATCH + state_sizes[0], state_sizes[1]),
            ("controller", scratch, controller_sizes[1])]))


__all__ = ["Layout", "HysteresisLayouts", "ControllerLayouts", "AxisLayouts", "hysteresis_layouts",
           "controller_layouts", "smc_layouts", "pid_layouts", "hyst_blocks", "hyst_state_slots",
           "controller_blocks", "controller_state_blocks", "smc_axis_blocks", "smc_filter_blocks",
           "smc_counts", "smc_read_counts", "smc_net_offsets",
           "smc_coupling_filter_blocks", "smc_velocity_input_filter_blocks", "smc_work_blocks",
           "guard_layouts"]
__all__ += sorted(k for k, v in list(globals().items()) if k.isupper() and isinstance(v, (int, dict)))
