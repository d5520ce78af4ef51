"""Geometric mechanics of a MER on flat ground: connection, height function, A_b*, stride.

The paper's model (its "Encoding with geometric mechanics"), made numerical:

- **Shape.** The lateral wave's weights ``w = (w1, w2)``: yaw joint ``k`` is
  ``w1 sin(2 pi S_n k/N) + w2 cos(2 pi S_n k/N)``. The legs are prescribed by the shape:
  the gait phase is ``t = atan2(w1, w2)`` (so the circular gait ``w = A_b (sin t, cos t)``
  is the reference firmware's gait, docs/firmware.md), leg ``i`` has phase
  ``psi = t - 2 pi S_n i/N + phi_lb`` (left; right + pi), shoulder ``A_leg cos(psi)``,
  and is in stance while ``sin(psi) > cos(pi d)``. Lift, pitch and the vertical wave
  play no part on flat ground.
- **Force balance.** Quasi-static (coasting number << 1), isotropic Coulomb friction with
  the same normal load on every stance foot: each stance foot's ground force has one
  magnitude and points against its slip velocity, and the net force and torque on the
  robot vanish. For a shape velocity ``wdot`` the body velocity ``xi = (x, y, theta)``
  rates, in the body frame, solves that balance. It is found as the minimiser of the
  frictional dissipation ``sum_j |v_j(xi)|`` (``v_j``: slip velocity of stance foot j),
  which is convex in ``xi`` and whose stationarity condition is exactly the balance;
  a foot that sticks (``v_j = 0``) then carries any force up to the friction limit.
  Solved by damped Newton steps on a smoothed dissipation, the smoothing shrunk level by
  level (continuation), vectorised over many shapes.
- **Body frame.** The centroid of the module centres, with the mean module heading (the
  frame that moves least with the body wave, so that the first-order integral below is
  close to the exact motion).
- **Connection.** ``xi`` is homogeneous of degree one and odd in ``wdot`` but not linear
  (Coulomb friction); the local connection ``A(w)`` (3 x 2), ``xi ~ A(w) wdot``, is the
  linear map that is exact along the local polar basis: the radial direction and the
  tangential one, which is the circular gaits' own, so along those gaits it is exact.
- **Height function.** ``H = dA^x_1/dw2 - dA^x_2/dw1``, the curl of the forward row
  with the sign that makes the forward gait's stride ``+ integral of H`` over the disc
  (the gait runs clockwise in the (w1, w2) plane); computed per grid cell as the line
  integral around it, because A jumps where contacts switch.
- **Stride.** ``stride(A_b)`` is the paper's first-order estimate, the line integral of
  ``A^x`` along the circle of radius ``A_b``. ``motion(A_b)`` integrates the exact
  quasi-static body velocity over one period on SE(2) instead (for checks).
  ``A_b*`` maximises ``stride`` (the amplitude beyond which a larger circle encloses
  height of the other sign).

The legs' phase makes the connection singular at ``w = 0`` (the legs move at any rate
while the body stands still): the stride at ``A_b -> 0`` is the legs' own, finite.

Units: lengths m, angles rad; a connection maps rad of shape change to m (or rad) of
body motion.

    gm = GeometricMechanics(load_robot("mer_n6_point").geometry)
    gm.connection(w)          # (M, 3, 2)
    gm.height_grid(1.6, 64)   # cell centres (rad), forward height function (m/rad^2)
    gm.stride(a_b)            # m per cycle, first order
    gm.a_b_star()             # rad, or None when the stride still grows at the yaw limit
    gm.a_sc()                 # rad, self-collision limit (solid parts, 1 cm foot rule)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .robot import self_collision
from .robot.geometry import RobotGeometry
from .robot.planar import planar_pose

DEFAULT_A_LEG = math.pi / 12
DEFAULT_PHASE_LB = -math.pi / 2   # the reference firmware's default (docs/firmware.md)
PHASES = 90                       # samples of a cycle in the line integrals (0.1 % of 360's)
_NEWTON_ITERATIONS = 30          # per smoothing level
_NEWTON_TOL = 1e-14               # Newton decrement, relative to the dissipation, that ends it
_EPS_LEVELS = 10.0 ** -np.arange(2, 10)  # smoothing of |v|, relative to the feet's speed


def _cost_many(xi, a, px, py, ux, uy, eps):
    """Smoothed dissipation of K trial velocities per point: xi (M, K, 3) -> (M, K)."""
    vx = xi[..., :1] - xi[..., 2:] * py[:, None] + ux[:, None]
    vy = xi[..., 1:2] + xi[..., 2:] * px[:, None] + uy[:, None]
    return (a[:, None] * np.sqrt(vx ** 2 + vy ** 2 + eps[:, None] ** 2)).sum(-1)


@dataclass(frozen=True)
class Prediction:
    """What the model predicts for a robot and gait family (the ``inspect`` figures).

    Attributes:
        a_sc: largest A_b without self-collision (rad): no solid parts of
            neighbouring modules touching, no adjacent feet closer than 1 cm.
        a_b_star: A_b of the longest first-order stride (rad); None when the stride still
            grows at the yaw joint limit.
        a_b_best: the paper's choice, min(A_SC, A_b*) (rad).
        stride_best: first-order stride at ``a_b_best`` (m per cycle).
        amplitudes, strides: the stride curve (rad, m per cycle).
    """

    a_sc: float
    a_b_star: float | None
    a_b_best: float
    stride_best: float
    amplitudes: np.ndarray
    strides: np.ndarray


class GeometricMechanics:
    """The quasi-static Coulomb-friction model of one robot and gait family.

    Args:
        geometry: the robot's geometry (module layout, leg length l).
        a_leg: A_leg, shoulder amplitude (rad).
        phase_lb: phi_lb, leg/body phase (rad).
        duty: d, commanded duty factor in (0, 1).
        spatial_period: S_n.
    """

    def __init__(self, geometry: RobotGeometry, a_leg: float = DEFAULT_A_LEG,
                 phase_lb: float = DEFAULT_PHASE_LB, duty: float = 0.5,
                 spatial_period: float = 1.0):
        if not 0 < duty < 1:
            raise ValueError(f"duty must be in (0, 1), got {duty}")
        self.geometry, self.a_leg, self.phase_lb = geometry, a_leg, phase_lb
        self.duty, self.spatial_period = duty, spatial_period
        n = geometry.body.pairs
        self.n = n
        self._beta = 2 * np.pi * spatial_period * np.arange(n - 1) / n   # body joints
        self._leg = 2 * np.pi * spatial_period * np.arange(n) / n        # modules

    # -- kinematics ------------------------------------------------------------------
    def _angles(self, r, t):
        """Yaw (M, N-1), shoulder (M, N, 2), stance (M, N, 2) at amplitude r, phase t."""
        r, t = np.asarray(r, float)[:, None], np.asarray(t, float)[:, None]
        yaw = r * np.cos(t - self._beta)
        psi = t - self._leg + self.phase_lb
        psi = np.stack([psi, psi + np.pi], axis=-1)
        stance = np.sin(psi) > math.cos(math.pi * self.duty)
        return yaw, self.a_leg * np.cos(psi), stance

    def _feet(self, r, t) -> tuple[np.ndarray, np.ndarray]:
        """Foot positions in the body frame (M, N, 2, 2) and stance (M, N, 2)."""
        yaw, shoulder, stance = self._angles(r, t)
        centres, headings, feet = planar_pose(self.geometry, yaw, shoulder)
        c = centres.mean(axis=1)[:, None, None, :]
        th = headings.mean(axis=1)[:, None, None]
        d = feet - c
        cos, sin = np.cos(th), np.sin(th)
        local = np.stack([cos * d[..., 0] + sin * d[..., 1],
                          -sin * d[..., 0] + cos * d[..., 1]], axis=-1)
        return local, stance

    def _rates(self, r, t, h: float = 1e-6):
        """Feet (M, N, 2, 2), stance, and their derivatives by r and by t (central)."""
        r, t = np.asarray(r, float), np.asarray(t, float)
        p, stance = self._feet(r, t)
        dr = (self._feet(r + h, t)[0] - self._feet(r - h, t)[0]) / (2 * h)
        dt = (self._feet(r, t + h)[0] - self._feet(r, t - h)[0]) / (2 * h)
        return p, stance, dr, dt

    # -- the force balance -----------------------------------------------------------
    @staticmethod
    def solve(p: np.ndarray, pdot: np.ndarray, stance: np.ndarray) -> np.ndarray:
        """Body velocity that balances the stance feet's Coulomb forces.

        Minimises the dissipation ``sum_j |v_j|`` (smoothed to ``sqrt(|v_j|^2 + eps^2)``,
        ``eps`` shrinking from 1e-2 to 1e-9 of the feet's speed, Newton to convergence at
        each level) from the least-squares answer, vectorised over the first axis.

        Args:
            p: (M, F, 2) foot positions in the body frame, m.
            pdot: (M, F, 2) their velocities relative to the body frame.
            stance: (M, F) bool, feet on the ground (equal loads).

        Returns:
            xi (M, 3): (x, y) velocity of the body frame's origin in its own axes and
            its yaw rate, in the units of ``pdot`` (per s, or per rad of shape).
        """
        a = stance.astype(float)
        px, py = p[..., 0], p[..., 1]
        ux, uy = pdot[..., 0], pdot[..., 1]
        n_feet = np.maximum(a.sum(1), 1)
        scale = np.sqrt((a * (ux ** 2 + uy ** 2)).sum(1) / n_feet)

        xi = GeometricMechanics._weighted_ls(a, px, py, ux, uy)   # 0 where no foot moves
        alphas = 0.5 ** np.array([0, 1, 2, 3, 4, 6, 8, 12, 16, 20])
        # continuation: Newton to convergence at each smoothing level, from the last
        for eps_rel in _EPS_LEVELS:
            live = np.flatnonzero(scale > 0)   # points still iterating at this level
            for _ in range(_NEWTON_ITERATIONS):
                if not len(live):
                    break
                al, bx, by, cx, cy, x = a[live], px[live], py[live], ux[live], uy[live], xi[live]
                eps = (eps_rel * scale[live])[:, None]
                vx = x[:, :1] - x[:, 2:] * by + cx
                vy = x[:, 1:2] + x[:, 2:] * bx + cy
                f = np.sqrt(vx ** 2 + vy ** 2 + eps ** 2)
                s, q = al / f, al / f ** 3
                kxx, kxy, kyy = s - q * vx * vx, -q * vx * vy, s - q * vy * vy
                h = np.empty(x.shape + (3,))
                h[:, 0, 0], h[:, 1, 1] = kxx.sum(1), kyy.sum(1)
                h[:, 0, 1] = h[:, 1, 0] = kxy.sum(1)
                h[:, 0, 2] = h[:, 2, 0] = (-by * kxx + bx * kxy).sum(1)
                h[:, 1, 2] = h[:, 2, 1] = (-by * kxy + bx * kyy).sum(1)
                h[:, 2, 2] = (by * by * kxx - 2 * bx * by * kxy + bx * bx * kyy).sum(1)
                h += np.eye(3) * (1e-12 * np.trace(h, axis1=1, axis2=2))[:, None, None]
                g = np.stack([(s * vx).sum(1), (s * vy).sum(1),
                              (s * (bx * vy - by * vx)).sum(1)], -1)
                step = -np.linalg.solve(h, g[..., None])[..., 0]
                trial = np.concatenate([x[:, None, :], x[:, None, :] + alphas[None, :, None]
                                        * step[:, None, :]], axis=1)
                costs = _cost_many(trial, al, bx, by, cx, cy, eps)
                best = np.argmin(costs, axis=1)
                xi[live] = trial[np.arange(len(live)), best]
                # Newton decrement g.H^-1.g against the dissipation
                decrement = -(g * step).sum(1)
                live = live[(decrement > _NEWTON_TOL * costs[:, 0]) & (best > 0)]
        return xi

    @staticmethod
    def _weighted_ls(a, px, py, ux, uy) -> np.ndarray:
        """The least-squares (viscous-friction) body velocity, a start for Newton."""
        m = np.empty(px.shape[:1] + (3, 3))
        m[:, 0, 0] = m[:, 1, 1] = a.sum(1)
        m[:, 0, 1] = m[:, 1, 0] = 0.0
        m[:, 0, 2] = m[:, 2, 0] = -(a * py).sum(1)
        m[:, 1, 2] = m[:, 2, 1] = (a * px).sum(1)
        m[:, 2, 2] = (a * (px ** 2 + py ** 2)).sum(1)
        m += np.eye(3) * (1e-12 * np.trace(m, axis1=1, axis2=2))[:, None, None]
        b = -np.stack([(a * ux).sum(1), (a * uy).sum(1), (a * (px * uy - py * ux)).sum(1)], -1)
        return np.linalg.solve(m, b[..., None])[..., 0]

    def body_velocity(self, w: np.ndarray, wdot: np.ndarray) -> np.ndarray:
        """The quasi-static body velocity (M, 3) at shapes ``w`` (M, 2), rates ``wdot``."""
        w, wdot = np.atleast_2d(w).astype(float), np.atleast_2d(wdot).astype(float)
        r, t = np.hypot(w[:, 0], w[:, 1]), np.arctan2(w[:, 0], w[:, 1])
        p, stance, dr, dt = self._rates(r, t)
        rdot = (w * wdot).sum(1) / r
        tdot = (w[:, 1] * wdot[:, 0] - w[:, 0] * wdot[:, 1]) / r ** 2
        pdot = dr * rdot[:, None, None, None] + dt * tdot[:, None, None, None]
        return self.solve(p.reshape(len(r), -1, 2), pdot.reshape(len(r), -1, 2),
                          stance.reshape(len(r), -1))

    def connection(self, w: np.ndarray) -> np.ndarray:
        """Local connection A(w), (M, 3, 2), rows x, y, theta: xi ~ A(w) wdot.

        The linear map that is exact along the local polar basis: the radial direction
        (the wave grows; the legs keep their phase) and the tangential one (the gait's
        own direction, clockwise). ``w`` is (M, 2) shapes (rad), none at the origin.
        """
        w = np.atleast_2d(w).astype(float)
        m = len(w)
        r, t = np.hypot(w[:, 0], w[:, 1]), np.arctan2(w[:, 0], w[:, 1])
        if np.any(r == 0):
            raise ValueError("the connection is singular at w = 0")
        p, stance, dr, dt = self._rates(r, t)
        e_r = w / r[:, None]                                    # d w / d r
        e_t = np.stack([np.cos(t), -np.sin(t)], axis=-1)        # d w / d t, over r
        # unit shape velocity e_r moves the feet by dr; e_t by dt / r
        pdot = np.concatenate([dr, dt / r[:, None, None, None]]).reshape(2 * m, -1, 2)
        xi = self.solve(np.concatenate([p, p]).reshape(2 * m, -1, 2), pdot,
                        np.concatenate([stance, stance]).reshape(2 * m, -1))
        xi_r, xi_t = xi[:m], xi[m:]
        return xi_r[:, :, None] * e_r[:, None, :] + xi_t[:, :, None] * e_t[:, None, :]

    def height_grid(self, extent: float, cells: int) -> tuple[np.ndarray, np.ndarray]:
        """Forward height function on a ``cells`` x ``cells`` grid over [-extent, extent]^2.

        Each cell's value is the line integral of A^x around it (clockwise, the gait's
        sense; midpoint rule on each edge) over its area, so that summing value x area
        over cells gives the stride gained inside them, contact switches included (A
        jumps across a switch, and a pointwise curl would miss the jump). The cells
        touching w = 0 hold the legs' own stride as a point source; they are NaN.

        Returns:
            centres (cells,) of the cells along w1 and w2 (rad), and H (cells, cells)
            indexed [w2 row, w1 column], m/rad^2.
        """
        n, h = cells, 2 * extent / cells
        edges = -extent + h * np.arange(n + 1)
        mids = edges[:-1] + h / 2
        # horizontal edges: (w1 = mid i, w2 = edge k); vertical edges: (w1 = edge k, w2 = mid j)
        hx, hy = np.meshgrid(mids, edges)                       # (n+1, n)
        vx, vy = np.meshgrid(edges, mids)                       # (n, n+1)
        w = np.concatenate([np.stack([hx.ravel(), hy.ravel()], -1),
                            np.stack([vx.ravel(), vy.ravel()], -1)])
        a = self.connection(w)[:, 0, :]
        a1 = a[:hx.size, 0].reshape(hx.shape)                   # A^x_1 on horizontal edges
        a2 = a[hx.size:, 1].reshape(vx.shape)                   # A^x_2 on vertical edges
        loop = h * ((a1[1:, :] - a1[:-1, :]) - (a2[:, 1:] - a2[:, :-1]))
        height = loop / h ** 2
        height[(np.abs(mids)[:, None] < h) & (np.abs(mids)[None, :] < h)] = np.nan
        return mids, height

    # -- gaits -----------------------------------------------------------------------
    def stride(self, a_b, phases: int = PHASES) -> np.ndarray:
        """First-order stride (m per cycle) of circular gaits of amplitudes ``a_b`` (rad).

        The line integral of A^x along ``w = A_b (sin t, cos t)`` (midpoint rule), i.e.
        the body-frame x velocity integrated over the period; at ``A_b = 0`` its limit
        (the legs alone).
        """
        a = np.atleast_1d(np.asarray(a_b, float))
        t = 2 * np.pi * (np.arange(phases) + 0.5) / phases
        rr, tt = np.repeat(a, phases), np.tile(t, len(a))
        p, stance, _, dt = self._rates(rr, tt)
        m = len(rr)
        xi = self.solve(p.reshape(m, -1, 2), dt.reshape(m, -1, 2), stance.reshape(m, -1))
        return xi[:, 0].reshape(len(a), phases).sum(1) * (2 * np.pi / phases)

    def motion(self, a_b: float, phases: int = 720) -> tuple[float, float, float]:
        """Net motion of the body frame over one period, exact quasi-static integration.

        The body velocity is solved at every phase from the shape's rate (no
        linearisation) and integrated on SE(2) (each step an exact exponential).

        Returns:
            (dx, dy, dtheta) in the starting body frame, m and rad.
        """
        t = 2 * np.pi * (np.arange(phases) + 0.5) / phases
        r = np.full(phases, float(a_b))
        p, stance, _, dt = self._rates(r, t)
        xi = self.solve(p.reshape(phases, -1, 2), dt.reshape(phases, -1, 2),
                        stance.reshape(phases, -1))
        step = 2 * np.pi / phases
        x = y = th = 0.0
        for vx, vy, om in xi * step:
            if abs(om) > 1e-12:
                s, c = math.sin(om), math.cos(om)
                dx, dy = (vx * s - vy * (1 - c)) / om, (vx * (1 - c) + vy * s) / om
            else:
                dx, dy = vx, vy
            x += math.cos(th) * dx - math.sin(th) * dy
            y += math.sin(th) * dx + math.cos(th) * dy
            th += om
        return x, y, th

    def a_b_star(self, top: float | None = None, step: float = 0.05,
                 fine: float = 0.01) -> float | None:
        """A_b (rad) of the longest first-order stride up to ``top`` (the yaw limit).

        A scan at ``step``, a second at ``fine`` around its best point, and a parabola
        through the best fine point and its neighbours. None when the best is at
        ``top`` (the stride still grows there).
        """
        return self._stride_curve(top, step, fine)[0]

    def _stride_curve(self, top, step, fine):
        top = self.geometry.limits.yaw if top is None else top
        a = np.concatenate([[0.0], np.arange(step, top, step), [top]])
        s = self.stride(a)
        k = int(np.argmax(s))
        if k == len(a) - 1:
            return None, a, s
        af = np.arange(max(a[k] - step, fine), min(a[k] + step, top) + 1e-12, fine)
        sf = self.stride(af)
        j = int(np.argmax(sf))
        star = float(af[j])
        if 0 < j < len(af) - 1:
            y0, y1, y2 = sf[j - 1], sf[j], sf[j + 1]
            den = y0 - 2 * y1 + y2
            if den < 0:
                star += 0.5 * fine * (y0 - y2) / den
        order = np.argsort(np.concatenate([a, af]))
        return star, np.concatenate([a, af])[order], np.concatenate([s, sf])[order]

    def a_sc(self) -> float:
        """A_SC (rad) for this gait family: the paper's 1 cm adjacent-foot rule, and the
        solid parts of neighbouring modules (legs, servo cases, bodies) not touching."""
        return self_collision.a_sc(self.geometry, self.a_leg, self.phase_lb,
                                   self.spatial_period)

    def predict(self, step: float = 0.05) -> Prediction:
        """A_SC, A_b*, the paper's choice min(A_SC, A_b*) and the stride curve."""
        top = self.geometry.limits.yaw
        star, amps, strides = self._stride_curve(top, step, 0.01)
        sc = self.a_sc()
        best = min(sc, star if star is not None else top)
        return Prediction(sc, star, best, float(self.stride(best)[0]), amps, strides)
