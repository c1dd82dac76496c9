"""A particle filter over the hand's 3D position and velocity, fed by two 2D trackers.

The paper (§IV-A, last paragraph) takes the two tracked ellipse centres as corresponding points,
triangulates them and lets a particle filter compensate the rough correspondence. Here each
particle is a state (x, y, z, vx, vy, vz) in the LEFT camera frame (metres, m/s):

- motion: constant velocity, white acceleration noise (`accel_sigma`, m/s^2);
- likelihood: reprojection error of the particle in each view against that view's tracked
  centre (undistorted pixels), each view's squared error weighted by its tracking score
  (Bhattacharyya coefficient, 0..1). A lost view contributes nothing, so the filter goes on
  with the other view's ray (2 constraints) and the motion model along the ray;
  a Student-t likelihood keeps one wild centre from wiping out the particle set;
- proposal (`proposal="optimal"`, the default): with both views present, each particle's
  motion noise is drawn given the measurement -- from p(x_t | x_{t-1}, z_t) for the
  triangulated point z_t with its covariance from the pixel noise (linear-Gaussian in
  position: Doucet, Godsill & Andrieu 2000) -- and weighted by p(z_t | x_{t-1}); that
  covariance is `measurement_cov` where the data gave one (`estimate_point_noise`: dense
  pairs err together in both views, so their depth noise is far below what independent
  pixel noise implies). With the
  prior proposal ("prior") a sharp measurement starves the cloud: measured on the studio
  recordings with dense stereo, the forward filter lagged fast reaches by up to 5 cm and
  ended worse than the raw points (1.26 vs 0.78 cm after a constant offset, box seed 1);
  with the optimal proposal it follows them (0.76 cm). A jump beyond `reinit_px` still
  restarts the filter; one view alone uses the prior proposal;
- resampling: systematic, only when the effective sample size falls below a fraction of N,
  followed by roughening (Gordon, Salmond & Smith 1993: jitter of K * range * N^(-1/d)) so the
  set never collapses onto one point;
- offline (a whole recording), `rts_smooth` runs a Rauch-Tung-Striebel backward pass over
  the filter's per-frame Gaussian summaries, using the future as well as the past;
- confidence: its own estimate of how much to trust the output (0..1) from the views' scores,
  the estimate's reprojection fit and the particle spread (see `FilterEstimate.confidence`).

Everything is vectorised over particles (one (N, 6) array, no Python loop per particle).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from demograsp.geometry.camera import StereoCamera


@dataclass
class FilterEstimate:
    """One filter output: position/velocity (left camera frame), 3x3 position covariance,
    confidence 0..1, the effective sample size fraction, the mean reprojection error of the
    estimate (px, views present) and whether the filter re-initialised this step."""

    p_left: np.ndarray
    v_left: np.ndarray
    cov: np.ndarray
    confidence: float
    ess: float
    reproj_px: float
    reinit: bool = False
    cov6: np.ndarray | None = None       # full (6, 6) covariance of position + velocity


class ParticleFilter3D:
    """Vectorised SIR particle filter over 3D position + velocity observed by a stereo pair.

    Parameters: `n_particles`; `pixel_sigma` = std of a tracked centre (px) for a view with score
    1; `accel_sigma` = hand acceleration noise (m/s^2) (`coast_accel_sigma` while one view is lost;
    `velocity_tau` = velocity relaxation time, s); `dt` = frame period (s); `init_sigma` =
    initial position spread (m) (depth gets `depth_factor` times more); `roughening` = Gordon's
    K; `resample_threshold` = ESS fraction that triggers resampling; `student_nu` = degrees of
    freedom of the Student-t likelihood (inf = Gaussian); `reinit_px` = when even the best
    particle is this far (px, both views present) the filter restarts at the triangulated point;
    `confidence_scale` = the particle spread (m) at which the spread term of the confidence
    halves; `proposal` = "optimal" (motion noise drawn given the triangulated measurement,
    see the module docstring) or "prior" (plain SIR); `seed` = seed or Generator for every
    random draw; `score_power` = each view's score is raised to this power before it weights
    that view's squared error (the confidence keeps the plain scores): >1 trusts a view whose
    histogram match dropped much less than a well-tracked one. `measurement_cov` (3, 3), left
    frame, m^2, or None: the triangulated point's noise covariance at scores 1, measured
    (`estimate_point_noise`) rather than derived from `pixel_sigma` with independent views --
    a pair projected from one dense-stereo 3D point has far less disparity noise than two
    independent centres (studio: 0.3 cm depth noise against the 3-4 cm the pixel model
    says); the views' scores still inflate it (by the pixel model's ratio).
    `robust_measurement`: the optimal proposal moves every particle toward the triangulated
    point whatever its weight, so one wild pair (a centroid pair among dense ones, a view
    just re-acquired) drags the whole cloud; with this on, the measurement covariance is
    inflated by the Student-t factor (nu + d2) / (nu + 3) of its distance d2 from the
    predicted cloud (one EM step of a Student-t measurement).
    `occlusion_lateral`: with an `update(depth_scale=s)` above 1 the measurement's whole
    covariance is first multiplied by s ** occlusion_lateral (then the ray's variance by s):
    the visible part of a hand mostly hidden behind an object is off across the ray as well
    (`offline.filter_centres`, `offline.OCCLUSION_LATERAL`).
    """

    def __init__(self, camera: StereoCamera, n_particles: int = 1500, pixel_sigma: float = 2.0,
                 accel_sigma: float = 4.0, dt: float = 1 / 25, init_sigma: float = 0.01,
                 depth_factor: float = 3.0, roughening: float = 0.1,
                 resample_threshold: float = 0.5, student_nu: float = 4.0,
                 reinit_px: float = 40.0, min_score: float = 0.05, velocity_tau: float = 1.0,
                 coast_accel_sigma: float = 2.0, coast_tau: float = 0.3,
                 confidence_scale: float = 0.05, proposal: str = "optimal",
                 seed: int | np.random.Generator | None = 0, score_power: float = 1.0,
                 measurement_cov: np.ndarray | None = None,
                 robust_measurement: bool = False, occlusion_lateral: float = 0.0) -> None:
        self.camera = camera
        self.n = int(n_particles)
        if self.n < 1:
            raise ValueError(f"n_particles must be >= 1, not {n_particles!r}")
        self.pixel_sigma = float(pixel_sigma)
        self.accel_sigma = float(accel_sigma)
        self.dt = float(dt)
        self.init_sigma = float(init_sigma)
        self.depth_factor = float(depth_factor)
        self.roughening = float(roughening)
        self.resample_threshold = float(resample_threshold)
        self.student_nu = float(student_nu)
        self.reinit_px = float(reinit_px)
        self.min_score = float(min_score)
        self.score_power = float(score_power)
        self.measurement_cov = None if measurement_cov is None else np.asarray(
            measurement_cov, float).reshape(3, 3)
        self.robust_measurement = bool(robust_measurement)
        if not float(occlusion_lateral) >= 0.0:
            raise ValueError(f"occlusion_lateral must be >= 0, not {occlusion_lateral!r}")
        self.occlusion_lateral = float(occlusion_lateral)
        self.velocity_tau = float(velocity_tau)
        self.coast_accel_sigma = float(coast_accel_sigma)
        self.coast_tau = float(coast_tau)
        self.confidence_scale = float(confidence_scale)
        if proposal not in ("prior", "optimal"):
            raise ValueError(f"proposal must be 'prior' or 'optimal', not {proposal!r}")
        self.proposal = proposal
        self._pending: tuple[float, float] | None = None   # (dt, accel sigma) not yet drawn
        self._depth_scale = 1.0
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.particles = np.zeros((self.n, 6))
        self.logw = np.full(self.n, -np.log(self.n))
        self.initialised = False
        self._K1, self._K2 = camera.K1, camera.K2
        self._R, self._T = camera.R, camera.T
        self.last: FilterEstimate | None = None

    # ------------------------------------------------------------------ set-up
    def init(self, p_left: np.ndarray, v_left: np.ndarray | None = None,
             sigma: float | None = None) -> None:
        """Start the particle cloud around a 3D point (left camera frame), with more spread
        along the viewing ray (depth is what triangulation gets worst)."""
        p = np.asarray(p_left, float).reshape(3)
        s = self.init_sigma if sigma is None else float(sigma)
        ray = p / max(np.linalg.norm(p), 1e-9)
        lateral = self.rng.normal(0.0, s, (self.n, 3))
        lateral -= (lateral @ ray)[:, None] * ray
        along = self.rng.normal(0.0, s * self.depth_factor, (self.n, 1)) * ray
        self.particles[:, :3] = p + lateral + along
        v = np.zeros(3) if v_left is None else np.asarray(v_left, float).reshape(3)
        self.particles[:, 3:] = v + self.rng.normal(0.0, 0.1, (self.n, 3))
        self.logw[:] = -np.log(self.n)
        self.initialised = True
        self._pending = None

    def init_ray(self, uv: np.ndarray, view: str = "left",
                 depth_range: tuple[float, float] = (0.4, 2.0)) -> None:
        """Start with one view only: particles spread along that view's ray (measured,
        distorted pixels) over `depth_range` (m along the ray in that camera's frame)."""
        u = self.camera.undistort(np.asarray(uv, float).reshape(1, 2), view)[0]
        self._init_ray_undistorted(u, view, depth_range)

    # ------------------------------------------------------------------ model
    def project(self, p_left: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pinhole projections (no distortion: measurements are undistorted first) of (N, 3)
        points into both views -> (N, 2), (N, 2)."""
        def proj(K: np.ndarray, p: np.ndarray) -> np.ndarray:
            h = p @ K.T
            return h[:, :2] / np.maximum(h[:, 2:3], 1e-9)
        return proj(self._K1, p_left), proj(self._K2, p_left @ self._R.T + self._T)

    def predict(self, dt: float | None = None, coast: bool = False) -> None:
        """Nearly-constant velocity with white acceleration noise; the velocity relaxes to 0
        with time constant `velocity_tau` (Singer's model: hands stop), which keeps a view's
        unobserved depth from running away while the other view is lost. `coast` (one view
        lost) uses the smaller `coast_accel_sigma` and the faster `coast_tau`: a single view's
        ray constrains no depth, a noisy depth velocity extrapolated runs away,
        and a wide cloud along it drifts away from the camera (far particles fit the ray's
        angular tolerance more easily), so the motion model must carry the depth alone."""
        dt = self.dt if dt is None else float(dt)
        sa = self.coast_accel_sigma if coast else self.accel_sigma
        tau = self.coast_tau if coast else self.velocity_tau
        self._draw_pending()
        if self.proposal == "optimal" and not coast:
            # deterministic part now; the noise is drawn in `update`, given the measurement
            self.particles[:, :3] += self.particles[:, 3:] * dt
            self.particles[:, 3:] *= _decay(dt, tau)
            self._pending = (dt, sa)
            return
        a = self.rng.normal(0.0, sa, (self.n, 3))
        self.particles[:, :3] += self.particles[:, 3:] * dt + 0.5 * a * dt * dt
        self.particles[:, 3:] = self.particles[:, 3:] * _decay(dt, tau) + a * dt

    def _draw_pending(self) -> None:
        """Add the motion noise a deferred (optimal-proposal) prediction has not drawn yet."""
        if self._pending is None:
            return
        dt, sa = self._pending
        self._pending = None
        a = self.rng.normal(0.0, sa, (self.n, 3))
        self.particles[:, :3] += 0.5 * a * dt * dt
        self.particles[:, 3:] += a * dt

    def _triangulate_cov(self, uv_l: np.ndarray, uv_r: np.ndarray, var_l: float, var_r: float
                         ) -> tuple[np.ndarray, np.ndarray]:
        """Triangulated point (left frame) of two undistorted pixels and its 3x3 covariance
        from the pixel variances (numerical Jacobian of the linear triangulation)."""
        import cv2

        def tri(a: np.ndarray) -> np.ndarray:
            X = cv2.triangulatePoints(self.camera.P1, self.camera.P2, a[:, :2].T, a[:, 2:].T)
            return (X[:3] / X[3]).T

        u = np.r_[uv_l, uv_r]
        eps = 0.05
        pts = tri(np.vstack([u, u + eps * np.eye(4), u - eps * np.eye(4)]))
        J = (pts[1:5] - pts[5:9]).T / (2 * eps)               # (3, 4)
        Rm = (J * np.array([var_l, var_l, var_r, var_r])) @ J.T
        return pts[0], Rm

    def _optimal_step(self, uv_l: np.ndarray, uv_r: np.ndarray, s_l: float, s_r: float
                      ) -> bool:
        """Draw the deferred motion noise from p(x_t | x_{t-1}, z_t) for the triangulated
        measurement z (linear-Gaussian in position: the optimal proposal, Doucet et al. 2000),
        and weight each particle by p(z_t | x_{t-1}) (Student-t on its Mahalanobis distance).
        Why: a sharp measurement (dense stereo gives the depth to a few mm) starves a prior
        proposal -- few particles land where the likelihood is -- so the cloud lags fast
        reaches; here every particle moves to where measurement and motion agree. False when
        the triangulation is unusable (the caller falls back to the prior proposal)."""
        dt, sa = self._pending  # type: ignore[misc]
        z, Rm = self._triangulate_cov(uv_l, uv_r, self.pixel_sigma ** 2 / s_l,
                                      self.pixel_sigma ** 2 / s_r)
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(Rm)) and z[2] > 0.05):
            return False
        if self.measurement_cov is not None:
            # measured noise shape and size; the scores inflate it as they do the pixel model
            _z1, R1 = self._triangulate_cov(uv_l, uv_r, self.pixel_sigma ** 2,
                                            self.pixel_sigma ** 2)
            ratio = float(np.trace(Rm) / max(np.trace(R1), 1e-30))
            Rm = self.measurement_cov * (ratio if np.isfinite(ratio) else 1.0)
        self._pending = None
        q = sa * sa
        Q = np.zeros((6, 6))
        Q[:3, :3] = np.eye(3) * (0.25 * dt ** 4 * q)
        Q[:3, 3:] = Q[3:, :3] = np.eye(3) * (0.5 * dt ** 3 * q)
        Q[3:, 3:] = np.eye(3) * (dt * dt * q)
        if self._depth_scale > 1.0:
            ray = z / max(float(np.linalg.norm(z)), 1e-9)
            # every axis x depth_scale ** occlusion_lateral, then the ray x depth_scale more
            Rm = Rm * self._depth_scale ** self.occlusion_lateral
            Rm = Rm + (self._depth_scale - 1.0) * float(ray @ Rm @ ray) * np.outer(ray, ray)
        if self.robust_measurement and np.isfinite(self.student_nu):
            # distance of the measurement from the predicted cloud: a wild one counts less
            w = np.exp(self.logw - np.max(self.logw))
            w /= w.sum()
            m = w @ self.particles[:, :3]
            dp = self.particles[:, :3] - m
            St = (dp * w[:, None]).T @ dp + Q[:3, :3] + Rm
            r = z - m
            d2 = float(r @ np.linalg.solve(St, r))
            if np.isfinite(d2):
                Rm = Rm * max(1.0, (self.student_nu + d2) / (self.student_nu + 3.0))
        S = Q[:3, :3] + Rm
        S_inv = np.linalg.inv(S)
        K = Q[:, :3] @ S_inv                                  # (6, 3)
        cov = Q - K @ Q[:3, :]
        evals, evecs = np.linalg.eigh(0.5 * (cov + cov.T))
        L = evecs * np.sqrt(np.maximum(evals, 0.0))
        innov = z - self.particles[:, :3]
        d2 = np.einsum("ni,ij,nj->n", innov, S_inv, innov)
        self.particles += innov @ K.T + self.rng.standard_normal((self.n, 6)) @ L.T
        if np.isfinite(self.student_nu):
            ll = -0.5 * (self.student_nu + 3.0) * np.log1p(d2 / self.student_nu)
        else:
            ll = -0.5 * d2
        ll[self.particles[:, 2] <= 0.05] = -np.inf
        self.logw = self.logw + ll
        return True

    def _log_like(self, uv_l: np.ndarray | None, uv_r: np.ndarray | None, s_l: float,
                  s_r: float) -> tuple[np.ndarray, np.ndarray]:
        pl, pr = self.project(self.particles[:, :3])
        ll = np.zeros(self.n)
        err_min = np.full(self.n, 0.0)
        behind = self.particles[:, 2] <= 0.05
        for uv, s, proj in ((uv_l, s_l, pl), (uv_r, s_r, pr)):
            if uv is None:
                continue
            d2 = np.sum((proj - uv) ** 2, axis=1)
            err_min = err_min + d2
            q = s * d2 / (self.pixel_sigma ** 2)
            if np.isfinite(self.student_nu):
                ll += -0.5 * (self.student_nu + 2.0) * np.log1p(q / self.student_nu)
            else:
                ll += -0.5 * q
        ll[behind] = -np.inf
        return ll, np.sqrt(err_min)

    # ------------------------------------------------------------------ update
    def update(self, uv_left: np.ndarray | None, uv_right: np.ndarray | None,
               score_left: float = 1.0, score_right: float = 1.0,
               depth_scale: float = 1.0) -> FilterEstimate:
        """Weight the particles by the tracked centres (pixels, distorted as measured; None or
        NaN = that view lost), resample when needed, return the estimate. `depth_scale` >= 1
        multiplies the triangulated measurement's variance along its viewing ray (optimal
        proposal only): the hand partly hidden behind a nearer object, whose visible part's
        centre is off in depth far more than across."""
        self._depth_scale = max(float(depth_scale), 1.0) if np.isfinite(depth_scale) else 1.0
        uv_l = self._clean(uv_left, score_left, "left")
        uv_r = self._clean(uv_right, score_right, "right")
        c_l = float(np.clip(score_left, self.min_score, 1.0)) if uv_l is not None else 0.0
        c_r = float(np.clip(score_right, self.min_score, 1.0)) if uv_r is not None else 0.0
        p = self.score_power
        s_l = float(np.clip(float(score_left) ** p, self.min_score, 1.0)) if uv_l is not None \
            else 0.0
        s_r = float(np.clip(float(score_right) ** p, self.min_score, 1.0)) if uv_r is not None \
            else 0.0
        reinit = False
        if not self.initialised:
            if uv_l is None and uv_r is None:
                raise RuntimeError("the filter needs at least one view to start")
            self._start(uv_l, uv_r)
            reinit = True
        moved = False
        if self._pending is not None:
            if not reinit and uv_l is not None and uv_r is not None:
                _ll, err0 = self._log_like(uv_l, uv_r, s_l, s_r)
                if np.min(err0) <= self.reinit_px:   # a jump restarts below, as before
                    moved = self._optimal_step(uv_l, uv_r, s_l, s_r)
            self._draw_pending()
        if moved:
            _ll, err = self._log_like(uv_l, uv_r, s_l, s_r)
            if np.min(err) > self.reinit_px:
                self._start(uv_l, uv_r)
                ll, err = self._log_like(uv_l, uv_r, s_l, s_r)
                self.logw = self.logw + ll
                reinit = True
            m = np.max(self.logw)
            if not np.isfinite(m):
                self.logw = np.full(self.n, -np.log(self.n))
            else:
                self.logw -= m + np.log(np.sum(np.exp(self.logw - m)))
        elif uv_l is not None or uv_r is not None:
            ll, err = self._log_like(uv_l, uv_r, s_l, s_r)
            if uv_l is not None and uv_r is not None and np.min(err) > self.reinit_px:
                # the cloud has lost the hand (or the hand jumped): restart at the measurement
                self._start(uv_l, uv_r)
                ll, err = self._log_like(uv_l, uv_r, s_l, s_r)
                reinit = True
            self.logw = self.logw + ll
            m = np.max(self.logw)
            if not np.isfinite(m):
                self.logw = np.full(self.n, -np.log(self.n))
            else:
                self.logw -= m + np.log(np.sum(np.exp(self.logw - m)))
        w = np.exp(self.logw)
        ess = 1.0 / float(np.sum(w * w)) / self.n
        est = self._estimate(w, ess, uv_l, uv_r, c_l, c_r, reinit)
        if ess < self.resample_threshold:
            self._resample(w)
        self.last = est
        return est

    def step(self, uv_left: np.ndarray | None, uv_right: np.ndarray | None,
             score_left: float = 1.0, score_right: float = 1.0,
             dt: float | None = None) -> FilterEstimate:
        """Predict (when already running) then update: one frame."""
        if self.initialised:
            self.predict(dt, coast=_one_view(uv_left, uv_right))
        return self.update(uv_left, uv_right, score_left, score_right)

    def _clean(self, uv, score: float, view: str) -> np.ndarray | None:
        if uv is None:
            return None
        uv = np.asarray(uv, float).reshape(2)
        if not np.all(np.isfinite(uv)) or not np.isfinite(score) or score <= 0:
            return None
        return self.camera.undistort(uv.reshape(1, 2), view)[0]

    def _start(self, uv_l: np.ndarray | None, uv_r: np.ndarray | None) -> None:
        if uv_l is not None and uv_r is not None:
            # both undistorted already: triangulate with the pinhole matrices
            import cv2
            X = cv2.triangulatePoints(self.camera.P1, self.camera.P2,
                                      uv_l.reshape(2, 1), uv_r.reshape(2, 1))
            p = (X[:3] / X[3]).ravel()
            if p[2] > 0.05 and np.all(np.isfinite(p)):
                self.init(p)
                return
        # one view (or a triangulation behind the camera): spread along a ray
        if uv_l is not None:
            self._init_ray_undistorted(uv_l, "left")
        else:
            self._init_ray_undistorted(uv_r, "right")

    def _init_ray_undistorted(self, u: np.ndarray, view: str,
                              depth_range: tuple[float, float] = (0.4, 2.0)) -> None:
        K = self._K1 if view == "left" else self._K2
        d = np.linalg.solve(K, np.array([u[0], u[1], 1.0]))
        d /= np.linalg.norm(d)
        depth = self.rng.uniform(depth_range[0], depth_range[1], (self.n, 1))
        p = depth * d
        self.particles[:, :3] = (p - self._T) @ self._R if view == "right" else p
        self.particles[:, 3:] = self.rng.normal(0.0, 0.1, (self.n, 3))
        self.logw[:] = -np.log(self.n)
        self.initialised = True
        self._pending = None

    def _estimate(self, w: np.ndarray, ess: float, uv_l, uv_r, s_l: float, s_r: float,
                  reinit: bool) -> FilterEstimate:
        mean = w @ self.particles
        d6 = self.particles - mean
        cov6 = (d6 * w[:, None]).T @ d6
        cov = cov6[:3, :3].copy()
        pl, pr = self.project(mean[None, :3])
        errs = [float(np.linalg.norm(p[0] - uv)) for p, uv in ((pl, uv_l), (pr, uv_r))
                if uv is not None]
        reproj = float(np.sqrt(np.mean(np.square(errs)))) if errs else float("nan")
        conf = self._confidence(cov, reproj, s_l, s_r)
        return FilterEstimate(mean[:3].copy(), mean[3:].copy(), cov, conf, ess, reproj, reinit,
                              cov6)

    def _confidence(self, cov: np.ndarray, reproj: float, s_l: float, s_r: float) -> float:
        """views term (mean score of the two views, a lost view counting 0) x fit term
        (reprojection error of the estimate against 3 pixel sigmas) x spread term (particle
        position std against `confidence_scale`, 5 cm: a hand-sized uncertainty)."""
        views = 0.5 * (s_l + s_r)
        fit = 1.0 if not np.isfinite(reproj) else float(
            np.exp(-0.5 * (reproj / (3.0 * self.pixel_sigma)) ** 2))
        spread = float(np.sqrt(max(np.trace(cov), 0.0)))
        return float(views * fit / (1.0 + (spread / self.confidence_scale) ** 2))

    def _resample(self, w: np.ndarray) -> None:
        """Systematic resampling, then roughening so duplicates spread out again."""
        positions = (self.rng.random() + np.arange(self.n)) / self.n
        cdf = np.cumsum(w)
        cdf[-1] = 1.0
        idx = np.searchsorted(cdf, positions)
        self.particles = self.particles[idx]
        if self.roughening > 0:
            span = np.ptp(self.particles, axis=0)
            sigma = self.roughening * span * self.n ** (-1.0 / 6.0)
            self.particles += self.rng.normal(0.0, 1.0, self.particles.shape) * sigma
        self.logw = np.full(self.n, -np.log(self.n))

    # ------------------------------------------------------------------ accessors
    @property
    def position(self) -> np.ndarray:
        w = np.exp(self.logw)
        return w @ self.particles[:, :3]

    @property
    def weights(self) -> np.ndarray:
        return np.exp(self.logw)


def _one_view(a, b) -> bool:
    """Exactly one of two measurements present (None or NaN = absent)."""
    def present(u) -> bool:
        return u is not None and bool(np.all(np.isfinite(np.asarray(u, float))))
    return present(a) != present(b)


def _decay(dt: float, tau: float) -> float:
    return float(np.exp(-dt / tau)) if np.isfinite(tau) and tau > 0 else 1.0


def rts_smooth(means: np.ndarray, covs: np.ndarray, dt: float | np.ndarray, accel_sigma: float,
               breaks: np.ndarray | None = None, velocity_tau: float = np.inf
               ) -> tuple[np.ndarray, np.ndarray]:
    """Rauch-Tung-Striebel backward pass over the filter's Gaussian summaries.

    `means` (T, 6) and `covs` (T, 6, 6) are the filtered posteriors (position, velocity) of a
    whole recorded sequence; the constant-velocity model with white acceleration noise
    `accel_sigma` links frame t to t+1 (`dt` scalar or (T-1,) periods), with the filter's
    velocity relaxation `velocity_tau` (s; inf = none). `breaks` (T,) bool marks
    frames where the filter restarted: nothing is smoothed across them. Offline use only (it
    needs the future); returns smoothed means and covariances.
    """
    means = np.asarray(means, float)
    covs = np.asarray(covs, float)
    n = len(means)
    dts = np.broadcast_to(np.asarray(dt, float), (max(n - 1, 0),))
    xs, Ps = means.copy(), covs.copy()
    brk = np.zeros(n, bool) if breaks is None else np.asarray(breaks, bool)
    eye = np.eye(6)
    for t in range(n - 2, -1, -1):
        if brk[t + 1]:
            continue
        F = eye.copy()
        F[:3, 3:] = np.eye(3) * dts[t]
        F[3:, 3:] = np.eye(3) * _decay(float(dts[t]), velocity_tau)
        G = np.vstack([np.eye(3) * 0.5 * dts[t] ** 2, np.eye(3) * dts[t]])
        Q = G @ G.T * accel_sigma ** 2
        Pp = F @ covs[t] @ F.T + Q
        C = covs[t] @ F.T @ np.linalg.pinv(Pp)
        xs[t] = means[t] + C @ (xs[t + 1] - F @ means[t])
        Ps[t] = covs[t] + C @ (Ps[t + 1] - Pp) @ C.T
    return xs, Ps


def _second_differences(track: np.ndarray, valid: np.ndarray | None, dim: int
                        ) -> np.ndarray | None:
    """x[t+1] - 2 x[t] + x[t-1] of a (T, dim) track over the frames where three finite
    (and `valid`) frames in a row exist, (M, dim); None when fewer than 10."""
    x = np.asarray(track, float).reshape(-1, dim)
    ok = np.all(np.isfinite(x), axis=1)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    good = ok[2:] & ok[1:-1] & ok[:-2]
    if good.sum() < 10:
        return None
    return (x[2:] - 2 * x[1:-1] + x[:-2])[good]


def estimate_pixel_noise(centers: np.ndarray, valid: np.ndarray | None = None,
                         floor: float = 0.3, ceiling: float = 6.0) -> float:
    """Robust std (px) of a tracked centre's frame-to-frame noise from its second differences.

    For a smooth path sampled fast enough, x[t+1] - 2 x[t] + x[t-1] is mostly noise, with
    variance 6 sigma^2 for white noise; the median absolute deviation keeps fast moves and
    jumps out. `centers` (T, 2); `valid` (T,) marks frames to use (runs are not bridged).
    The result is clipped to [floor, ceiling]. Used to set `pixel_sigma` offline.
    """
    d2 = _second_differences(centers, valid, 2)
    if d2 is None:
        return float(np.clip(2.0, floor, ceiling))
    d2 = d2.ravel()
    mad = np.median(np.abs(d2 - np.median(d2)))
    return float(np.clip(1.4826 * mad / np.sqrt(6.0), floor, ceiling))


def estimate_point_noise(points: np.ndarray, valid: np.ndarray | None = None,
                         floor: float = 1e-3) -> np.ndarray:
    """Robust 3x3 noise covariance (m^2) of a 3D track from its second differences.

    As `estimate_pixel_noise`, in 3D: x[t+1] - 2 x[t] + x[t-1] of a smooth path is mostly
    noise with covariance 6 C; frames beyond the 99 % chi-square bound of a first robust
    estimate (fast moves, jumps) are left out and C is estimated again. `points` (T, 3);
    `valid` (T,) marks frames to use (runs are not bridged). Each eigenvalue is kept at least
    `floor`^2 (m). Why: the filter's measurement covariance from pixel noise assumes the two
    views' errors are independent, which overstates the depth noise of a pair that comes
    from one 3D point tenfold (`ParticleFilter3D` `measurement_cov`)."""
    d2 = _second_differences(points, valid, 3)
    if d2 is None:
        return np.eye(3) * floor ** 2
    mad = 1.4826 * np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    C = np.diag(np.maximum(mad, 1e-12) ** 2)
    for _ in range(2):
        s = np.linalg.svd(C, compute_uv=False)
        if s[-1] > 1e-12 * s[0]:
            Ci = np.linalg.inv(C)
        else:
            # a track that does not move along some axis at all (a still, noise-free synthetic
            # scene) has a singular C: its eigenvalues kept at 1e-12 of the largest at least,
            # and at (1e-12 m)^2 as for the first estimate
            ev, V = _eig_floored(C, max(1e-12 * float(s[0]), 1e-24))
            Ci = (V / ev) @ V.T
        m = np.einsum("ni,ij,nj->n", d2, Ci, d2) < 11.34   # chi2(3), 99 %
        if m.sum() < 10:
            break
        # the trimmed sample's covariance, corrected for the trimming (3D normal at 99 %)
        C = np.cov(d2[m].T, bias=True) / 0.9647
    evals, evecs = _eig_floored(C / 6.0, floor ** 2)
    return (evecs * evals) @ evecs.T


def _eig_floored(C: np.ndarray, low: float) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (each at least `low`) and eigenvectors of the symmetric part of `C`."""
    evals, evecs = np.linalg.eigh(0.5 * (C + C.T))
    return np.maximum(evals, low), evecs
