"""Constraint regressors τ = Φ θ for each primary contact (docs/model.md, 'Primary contacts').

Every model works on plain floats from one 50 Hz sample: tip (x, y) in metres, the peg angle
θ as ``c = cos θ``, ``s = sin θ`` (and θ itself), and ``q``, the already-known properties the
contact needs, in the order of :attr:`ContactModel.needs` (paper §III-A step 6: substitution).

Three kinds of model:

- ``fit``: p ≥ 2 unknown parameters, tested by R² (paper eq. 7) or χ²;
- ``single``: one unknown, each sample gives a value τ_j (φ = [1]); tested by σ (paper §III-A,
  last paragraph; eq. 17);
- ``residual``: every parameter known; only a residual r_j (metres) is tested.

A ``fit``/``single`` model also has a residual form once its own properties are known.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from propid.core.model.properties import Contact

Row = tuple[tuple[float, ...], float]


@dataclass(frozen=True)
class ContactModel:
    """One primary contact's regression (docs/model.md table row).

    ``row(x, y, c, s, theta, q) -> (phi, tau)``; ``dtau(x, y, c, s, theta, q)`` is ∂τ/∂q
    (the regressor Φ never depends on q for these contacts); ``to_props(theta_hat, q)`` maps
    fitted parameters to properties; ``residual(x, y, c, s, theta, qr) -> r² (m²)`` with
    ``qr`` the values of :attr:`residual_needs`.
    """

    contact: Contact
    kind: str  # "fit" | "single" | "residual"
    params: tuple[str, ...]
    estimates: tuple[str, ...]
    needs: tuple[str, ...]
    residual_needs: tuple[str, ...]
    row: Callable[..., Row] | None
    dtau: Callable[..., tuple[float, ...]] | None
    to_props: Callable[[tuple[float, ...], tuple[float, ...]], tuple[float, ...]] | None
    residual: Callable[..., float]
    has_intercept: bool = False
    #: Per-sample forms with q bound (the segmenter's hot path; the same arithmetic, so the
    #: same bits as ``row``/``dtau``/``residual``): ``row_at(q)(x, y, c, s, θ) -> (φ..., τ)``,
    #: ``commit_at(q)(...) -> (φ..., τ, ∂τ/∂q...)``, ``residual_at(qr)(...) -> r²``.
    row_at: Callable[[tuple], Callable[..., tuple[float, ...]]] | None = None
    commit_at: Callable[[tuple], Callable[..., tuple[float, ...]]] | None = None
    residual_at: Callable[[tuple], Callable[..., float]] | None = None

    @property
    def n_params(self) -> int:
        return len(self.params)


# --- corner_on_table (B' while sliding): Y = [X, 1, −sin θ, −cos θ]·[M, B, a, b] (eq. 15) ---


def _table_row(x: float, y: float, c: float, s: float, th: float, q: tuple) -> Row:
    return (x, 1.0, -s, -c), y


def _table_dtau(x: float, y: float, c: float, s: float, th: float, q: tuple) -> tuple:
    return ()


def _table_props(t: tuple[float, ...], q: tuple) -> tuple[float, ...]:
    """[M, B, a, b] → (table_slope, table_offset, peg_width, peg_length) (docs/model.md)."""
    m, b0, a, b = t
    k = 1.0 + m * m
    cx = (a - m * b) / k
    cy = (b + m * a) / k
    return (m, b0, -2.0 * cx, -cy)


def _table_residual(x: float, y: float, c: float, s: float, th: float, q: tuple) -> float:
    """q = (table_slope, table_offset, peg_width, peg_length): (Y − Φθ)²."""
    m, b0, w, length = q
    cx, cy = -0.5 * w, -length
    a = cx + m * cy
    b = cy - m * cx
    r = y - (m * x + b0 - a * s - b * c)
    return r * r


def _table_rows(q: tuple) -> Callable[..., tuple[float, ...]]:
    def row(x: float, y: float, c: float, s: float, th: float) -> tuple[float, ...]:
        return (x, 1.0, -s, -c, y)

    return row


def _table_residual_at(q: tuple) -> Callable[..., float]:
    m, b0, w, length = q
    cx, cy = -0.5 * w, -length
    a = cx + m * cy
    b = cy - m * cx

    def res(x: float, y: float, c: float, s: float, th: float) -> float:
        r = y - (m * x + b0 - a * s - b * c)
        return r * r

    return res


# --- hole_corner_on_peg_side (A): X cos θ + Y sin θ − w/2 = [cos θ, sin θ]·[α, β] (eq. 16) ---


def _corner_row(x: float, y: float, c: float, s: float, th: float, q: tuple) -> Row:
    return (c, s), x * c + y * s - 0.5 * q[0]


def _corner_dtau(x: float, y: float, c: float, s: float, th: float, q: tuple) -> tuple:
    return (-0.5,)


def _corner_props(t: tuple[float, ...], q: tuple) -> tuple[float, ...]:
    return (t[0], t[1])


def _corner_residual(x: float, y: float, c: float, s: float, th: float, q: tuple) -> float:
    """q = (peg_width, hole_corner_x, hole_corner_y)."""
    w, al, be = q
    r = x * c + y * s - 0.5 * w - (al * c + be * s)
    return r * r


def _corner_row_at(q: tuple) -> Callable[..., tuple[float, ...]]:
    hw = 0.5 * q[0]

    def row(x: float, y: float, c: float, s: float, th: float) -> tuple[float, ...]:
        return (c, s, x * c + y * s - hw)

    return row


def _corner_commit_at(q: tuple) -> Callable[..., tuple[float, ...]]:
    hw = 0.5 * q[0]

    def row(x: float, y: float, c: float, s: float, th: float) -> tuple[float, ...]:
        return (c, s, x * c + y * s - hw, -0.5)

    return row


def _corner_residual_at(q: tuple) -> Callable[..., float]:
    w, al, be = q
    hw = 0.5 * w

    def res(x: float, y: float, c: float, s: float, th: float) -> float:
        r = x * c + y * s - hw - (al * c + be * s)
        return r * r

    return res


# --- peg_corner_on_right_wall (B): ρ_j, the single unknown (eq. 17) ---


def rho_j(x: float, y: float, c: float, s: float, w: float, length: float, m: float) -> float:
    """ρ_j = X + M Y + (w/2)(cos θ + M sin θ) + L (sin θ − M cos θ), metres (docs/model.md)."""
    return x + m * y + 0.5 * w * (c + m * s) + length * (s - m * c)


def _wall_row(x: float, y: float, c: float, s: float, th: float, q: tuple) -> Row:
    return (1.0,), rho_j(x, y, c, s, q[0], q[1], q[2])


def _wall_dtau(x: float, y: float, c: float, s: float, th: float, q: tuple) -> tuple:
    w, length, m = q
    return (0.5 * (c + m * s), s - m * c, y + 0.5 * w * s - length * c)


def _ident_props(t: tuple[float, ...], q: tuple) -> tuple[float, ...]:
    return (t[0],)


def _wall_residual(x: float, y: float, c: float, s: float, th: float, q: tuple) -> float:
    """q = (peg_width, peg_length, table_slope, hole_right_wall)."""
    r = rho_j(x, y, c, s, q[0], q[1], q[2]) - q[3]
    return r * r


def _wall_row_at(q: tuple) -> Callable[..., tuple[float, ...]]:
    w, length, m = q
    hw = 0.5 * w

    def row(x: float, y: float, c: float, s: float, th: float) -> tuple[float, ...]:
        return (1.0, x + m * y + hw * (c + m * s) + length * (s - m * c))

    return row


def _wall_commit_at(q: tuple) -> Callable[..., tuple[float, ...]]:
    w, length, m = q
    hw = 0.5 * w

    def row(x: float, y: float, c: float, s: float, th: float) -> tuple[float, ...]:
        u = c + m * s
        v = s - m * c
        return (1.0, x + m * y + hw * u + length * v, 0.5 * u, v, y + hw * s - length * c)

    return row


def _wall_residual_at(q: tuple) -> Callable[..., float]:
    w, length, m, rho = q
    hw = 0.5 * w

    def res(x: float, y: float, c: float, s: float, th: float) -> float:
        r = x + m * y + hw * (c + m * s) + length * (s - m * c) - rho
        return r * r

    return res


# --- peg_corner_on_bottom (B' while seating): depth D_j of the lowest corner ---


def _lowest_corner(
    x: float, y: float, c: float, s: float, w: float, length: float, m: float, b0: float
) -> tuple[float, float, float, float]:
    """(D_j, x_i, y_i, σ) of the peg corner deepest below the table (σ = −1 left, +1 right)."""
    k = math.sqrt(1.0 + m * m)
    hw = 0.5 * w
    xl, yl = x - hw * c + length * s, y - hw * s - length * c
    xr, yr = x + hw * c + length * s, y + hw * s - length * c
    dl = (m * xl + b0 - yl) / k
    dr = (m * xr + b0 - yr) / k
    if dl >= dr:
        return dl, xl, yl, -1.0
    return dr, xr, yr, 1.0


CLEARANCE_NEEDS = ("peg_width", "peg_length", "table_slope", "table_offset")


def clearance(x: float, y: float, c: float, s: float, known: dict[str, float]) -> float | None:
    """Height (m) of the peg's lowest corner above the table line y = Mx + B (negative: in
    the hole); None while the table and peg are not known, or not a peg (a width or length
    ≤ 0: a slide whose rocking did not determine them)."""
    try:
        w, length, m, b0 = (known[k] for k in CLEARANCE_NEEDS)
    except KeyError:
        return None
    if not (w > 0.0 and length > 0.0):
        return None
    return -_lowest_corner(x, y, c, s, w, length, m, b0)[0]


def _bottom_row(x: float, y: float, c: float, s: float, th: float, q: tuple) -> Row:
    return (1.0,), _lowest_corner(x, y, c, s, q[0], q[1], q[2], q[3])[0]


def _bottom_dtau(x: float, y: float, c: float, s: float, th: float, q: tuple) -> tuple:
    w, length, m, b0 = q
    d, xi, _yi, sg = _lowest_corner(x, y, c, s, w, length, m, b0)
    k = math.sqrt(1.0 + m * m)
    return (
        0.5 * sg * (m * c - s) / k,
        (m * s + c) / k,
        xi / k - d * m / (k * k),
        1.0 / k,
    )


def _bottom_residual(x: float, y: float, c: float, s: float, th: float, q: tuple) -> float:
    """q = (peg_width, peg_length, table_slope, table_offset, hole_depth)."""
    r = _lowest_corner(x, y, c, s, q[0], q[1], q[2], q[3])[0] - q[4]
    return r * r


def _bottom_row_at(q: tuple) -> Callable[..., tuple[float, ...]]:
    w, length, m, b0 = q
    k = math.sqrt(1.0 + m * m)
    hw = 0.5 * w

    def row(x: float, y: float, c: float, s: float, th: float) -> tuple[float, ...]:
        hc, hs, ls, lc = hw * c, hw * s, length * s, length * c
        dl = (m * (x - hc + ls) + b0 - (y - hs - lc)) / k
        dr = (m * (x + hc + ls) + b0 - (y + hs - lc)) / k
        return (1.0, dl if dl >= dr else dr)

    return row


def _bottom_commit_at(q: tuple) -> Callable[..., tuple[float, ...]]:
    w, length, m, b0 = q
    k = math.sqrt(1.0 + m * m)
    hw = 0.5 * w
    kk = k * k
    ik = 1.0 / k

    def row(x: float, y: float, c: float, s: float, th: float) -> tuple[float, ...]:
        hc, hs, ls, lc = hw * c, hw * s, length * s, length * c
        xl = x - hc + ls
        xr = x + hc + ls
        dl = (m * xl + b0 - (y - hs - lc)) / k
        dr = (m * xr + b0 - (y + hs - lc)) / k
        if dl >= dr:
            return (1.0, dl, -0.5 * (m * c - s) / k, (m * s + c) / k, xl / k - dl * m / kk, ik)
        return (1.0, dr, 0.5 * (m * c - s) / k, (m * s + c) / k, xr / k - dr * m / kk, ik)

    return row


def _bottom_residual_at(q: tuple) -> Callable[..., float]:
    w, length, m, b0, depth = q
    k = math.sqrt(1.0 + m * m)
    hw = 0.5 * w

    def res(x: float, y: float, c: float, s: float, th: float) -> float:
        hc, hs, ls, lc = hw * c, hw * s, length * s, length * c
        dl = (m * (x - hc + ls) + b0 - (y - hs - lc)) / k
        dr = (m * (x + hc + ls) + b0 - (y + hs - lc)) / k
        r = (dl if dl >= dr else dr) - depth
        return r * r

    return res


# --- peg_side_on_right_wall (C, C'): the peg's right side against the wall; residual only ---


def _side_residual(x: float, y: float, c: float, s: float, th: float, q: tuple) -> float:
    """q = (peg_width, table_slope, table_offset, hole_right_wall): the distance² (m²) of the
    wall's top corner H_r (right wall x + M y = ρ meets the table y = M x + B) from the peg's
    right side x_T = +w/2. Zero when the side is flush on the wall (θ = atan M, c_right on the
    wall: docs/model.md's C) and also when the peg, pushed past flush, pivots on H_r (its lower
    part then leaves the wall: the simulator's peg_side_on_right_wall, core/sim/contact.py).
    In seat (θ > atan M, c_right on the wall at depth d) it is ≈ d·sin(θ − atan M)."""
    w, m, b0, rho = q
    hx = (rho - m * b0) / (1.0 + m * m)
    hy = m * hx + b0
    r = (hx - x) * c + (hy - y) * s - 0.5 * w
    return r * r


def _side_residual_at(q: tuple) -> Callable[..., float]:
    w, m, b0, rho = q
    hx = (rho - m * b0) / (1.0 + m * m)
    hy = m * hx + b0
    hw = 0.5 * w

    def res(x: float, y: float, c: float, s: float, th: float) -> float:
        r = (hx - x) * c + (hy - y) * s - hw
        return r * r

    return res


_G = ("peg_width", "peg_length", "table_slope")

MODELS: dict[Contact, ContactModel] = {
    Contact.CORNER_ON_TABLE: ContactModel(
        Contact.CORNER_ON_TABLE,
        "fit",
        ("M", "B", "a", "b"),
        ("table_slope", "table_offset", "peg_width", "peg_length"),
        (),
        ("table_slope", "table_offset", "peg_width", "peg_length"),
        _table_row,
        _table_dtau,
        _table_props,
        _table_residual,
        has_intercept=True,
        row_at=_table_rows,
        commit_at=_table_rows,
        residual_at=_table_residual_at,
    ),
    Contact.HOLE_CORNER_ON_PEG_SIDE: ContactModel(
        Contact.HOLE_CORNER_ON_PEG_SIDE,
        "fit",
        ("alpha", "beta"),
        ("hole_corner_x", "hole_corner_y"),
        ("peg_width",),
        ("peg_width", "hole_corner_x", "hole_corner_y"),
        _corner_row,
        _corner_dtau,
        _corner_props,
        _corner_residual,
        row_at=_corner_row_at,
        commit_at=_corner_commit_at,
        residual_at=_corner_residual_at,
    ),
    Contact.PEG_CORNER_ON_RIGHT_WALL: ContactModel(
        Contact.PEG_CORNER_ON_RIGHT_WALL,
        "single",
        ("rho",),
        ("hole_right_wall",),
        _G,
        (*_G, "hole_right_wall"),
        _wall_row,
        _wall_dtau,
        _ident_props,
        _wall_residual,
        has_intercept=True,
        row_at=_wall_row_at,
        commit_at=_wall_commit_at,
        residual_at=_wall_residual_at,
    ),
    Contact.PEG_CORNER_ON_BOTTOM: ContactModel(
        Contact.PEG_CORNER_ON_BOTTOM,
        "single",
        ("D",),
        ("hole_depth",),
        (*_G, "table_offset"),
        (*_G, "table_offset", "hole_depth"),
        _bottom_row,
        _bottom_dtau,
        _ident_props,
        _bottom_residual,
        has_intercept=True,
        row_at=_bottom_row_at,
        commit_at=_bottom_commit_at,
        residual_at=_bottom_residual_at,
    ),
    Contact.PEG_SIDE_ON_RIGHT_WALL: ContactModel(
        Contact.PEG_SIDE_ON_RIGHT_WALL,
        "residual",
        (),
        (),
        (),
        ("peg_width", "table_slope", "table_offset", "hole_right_wall"),
        None,
        None,
        None,
        _side_residual,
        residual_at=_side_residual_at,
    ),
}


def hole_width(rho: float, alpha: float, beta: float, m: float) -> float:
    """W_h = (ρ − α − M β)/√(1+M²), metres (docs/model.md)."""
    return (rho - alpha - m * beta) / math.sqrt(1.0 + m * m)


#: Derived properties: key → (inputs, function of the inputs' values).
DERIVED: dict[str, tuple[tuple[str, ...], Callable[..., float]]] = {
    "hole_width": (
        ("hole_right_wall", "hole_corner_x", "hole_corner_y", "table_slope"),
        hole_width,
    ),
}


def derive(values: dict[str, float], keys: Iterable[str], replace: bool = False) -> None:
    """Add to ``values`` (SI) the derived properties among ``keys`` whose inputs it holds
    (``DERIVED``); ``replace``: recompute those it already has (their inputs changed)."""
    for key in keys:
        if key in DERIVED and (replace or key not in values):
            inputs, fn = DERIVED[key]
            if all(k in values for k in inputs):
                values[key] = float(fn(*(values[k] for k in inputs)))
