"""The generalized policy gradient of Sec. 2.1 for a linear Gaussian policy.

Policy: a_t = s_t^T theta_t with theta_t following the beta chain of Eq. 5 around the
learned mean mu, marginal covariance Sigma_theta (Lambda^{-1} in the paper). The
gradient of the expected return J = E[sum_t r_t] is estimated as (Sec. 2.1)::

    grad J ~ mean_episodes sum_t grad_mu log pi(a_0..a_t | s_0..s_t) (r_t - b_t)
           = mean_episodes sum_j g_j R_j,        R_j = sum_{t>=j} (r_t - b_t),

where g_j is the increment of the prefix score at step j. The baseline b_t is the
per-step mean of r_t over the iteration's episodes ("the average reward of that
iteration", Sec. 3.1). The update is mu <- mu + alpha grad J, through optax with the
step size injected as a traced hyper-parameter, so alpha is a grid axis like beta.

Estimators of the prefix scores (all unbiased for the same gradient):

* ``"action"`` (the paper's): the actions of an episode are jointly Gaussian,
  a ~ N(S mu, Sigma) with Sigma_jk = s_j^T Sigma_theta s_k (1-beta)^|j-k|. With
  L = chol(Sigma), z = L^{-1}(a - S mu), G = L^{-1} S, g_j = z_j G_j
  (:func:`prefix_scores_cholesky`, O(T^3)). The same numbers come from a Kalman filter
  on the state-space form (hidden theta_t, observation a_t = s_t^T theta_t) with a
  sensitivity recursion for d m_t / d mu (:func:`prefix_scores_kalman`, O(T d^3), used
  by default because it vectorises over episodes and is far cheaper for small d).
  beta = 1 gives G(PO)MDP; beta = 0 makes Sigma singular.
* ``"parameter"``: the likelihood of the sampled parameter path,
  g_0 = Sigma_theta^{-1}(theta_0 - mu), g_j = Sigma_theta^{-1}(theta_j - (1-beta)
  theta_{j-1} - beta mu) / (2 - beta); well defined for every beta, PEPG at beta = 0.

Tiny beta: for 0 < beta the action covariance becomes ill-conditioned as beta -> 0
(the innovation variance of step j shrinks like 2 beta |s_j|^2 once theta is
pinned down), and at beta = 0 it is singular. The Kalman form with a Joseph-form
covariance update stays accurate far down: on point-mass episodes its float32 scores
are within 2e-4 (relative) of float64 at beta = 1e-6 and within 1.5e-2 at 1e-9
(``python benchmarks/tiny_beta.py``). For beta < ``beta_switch`` (default 1e-6) the
``"action"`` estimator uses the parameter-path scores instead, which at beta = 0 are
exactly PEPG with the correct Sigma_theta^{-1} (the paper's Lambda^{-1}(theta_0 - mu)
is the same only for unit covariance). The threshold is a config field; per
iteration, ``metrics["used_parameter_scores"]`` says which form was used (a designed,
configured choice that is the same in every iteration of a grid cell, so it is an
ordinary metric and not a health measure).

Health (the ``health_*`` metrics, values in [0, 1] per update, summarised per condition
in ``summary.json``; see :func:`gexplore.results.health_summary`). Two fallbacks can
change an update, and each is counted in every iteration:

* ``health_nonfinite_grad``: 1.0 when the gradient had a NaN or inf entry, else 0.0.
  Such a step is skipped (mu is left unchanged rather than poisoned with NaN), and
  ``grad_norm`` of that iteration is the norm of the gradient's finite entries only
  (0 when no entry is finite), so ``grad_norm`` is never NaN and the flag, not a
  zero norm, says the step was skipped.
* ``health_innovation_floor``: the fraction of the iteration's (episode, step)
  Kalman innovations whose variance s_t^T P_t s_t fell below the smallest normal
  float and was raised to it (:func:`kalman_filter`). That happens when the action
  covariance is singular in floating point, e.g. beta below about 1e-6 with
  ``beta_switch = 0``, and the scores of those steps are then meaningless. It is 0
  whenever the parameter-path scores are used (the Kalman form is not), and for the
  schemes that do not use the Kalman form.

Baselines (Sec. 3.1-3.2; ``pg.conditions``). Every exploration scheme of
:mod:`gexplore.exploration` makes an episode's actions Gaussian given its states,
a ~ N(S mu, Sigma_a), so the prefix scores are those of Sec. 2.1 with the scheme's own
T x T covariance (:func:`action_covariance`; sigma = the action-noise std)::

    chain        Sigma_jk = s_j^T Sigma_theta s_k (1-beta)^|j-k|
    white        Sigma_jk = sigma^2 delta_jk
    coherent     Sigma_jk = sigma^2 (1-beta)^|j-k|
    ou           Sigma_jk = sigma^2 exp(-kappa dt |j-k|)
    colored      Sigma_jk = sigma^2 K_jk,  K = exploration.colored_correlation(c, T)
    piecewise    Sigma_jk = s_j^T Sigma_theta s_k 1[floor(j/n) == floor(k/n)]

* Action noise (white, coherent, ou, colored): Sigma_a = sigma^2 K does not depend on
  the states, and a - S mu is the noise itself. White, coherent and OU noise are AR(1)
  (rho = 0, 1 - beta, exp(-kappa dt)), whose Cholesky factor is the innovation form:
  g_0 = n_0 / sigma^2 s_0, g_j = (n_j - rho n_{j-1}) / ((1 - rho^2) sigma^2)
  (s_j - rho s_{j-1}) with n_j = a_j - s_j^T mu (:func:`prefix_scores_ar1`, O(T)).
  Colored noise has no finite state: one Cholesky of sigma^2 K per iteration, shared
  by all episodes (:func:`prefix_scores_from_cholesky`, the general form
  :func:`prefix_scores_gaussian` with a precomputed factor). Coherent noise needs
  beta > 0: at beta = 0 the noise is one constant offset, Sigma_a has rank 1 and its
  support moves with mu, so no score exists.
* Piecewise constant: within a block the actions are a = S_b theta_b, so Sigma_a is
  singular as soon as a block is longer than d (and, with consecutive states nearly
  collinear, ill-conditioned already at n = 2 = d), exactly as at beta = 0. For n >= 2
  the scores are the parameter-path / PEPG form per block,
  g_j = Sigma_theta^{-1}(theta_j - mu) at each block start j = 0, n, 2n, ... and 0
  elsewhere (:func:`prefix_scores_piecewise`): the exact likelihood gradient of the
  block draws, unbiased for the same gradient. For n = 1 (no repeat) Sigma_a is
  diagonal and the action form is G(PO)MDP, as for the chain at beta = 1; with
  ``estimator = "parameter"`` the block form is used for every n. So n = 1 gives the
  same gradient as beta = 1 and n >= T the same as beta = 0.

Action-noise scale: the paper does not give it. ``pg.action_noise_std`` (default 9.03)
matches the noise's standard deviation to that of the initial policy's action
a_0 = s_0^T theta at the first state: E[s_0^T Sigma_theta s_0] = 7.5^2 + 5^2 + 0^2 +
0.5^2 = 81.5 for Sec. 3.1's x_0 ~ N(-7.5, 5^2), xdot_0 ~ N(0, 0.5^2), Sigma_theta = I,
and sqrt(81.5) = 9.03.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
import scipy.linalg

from gexplore import exploration as ex
from gexplore.experiment import Experiment, at_full_precision
from gexplore.exploration import correlation_matrix
from gexplore.rollout import Episode, rollout

ESTIMATORS = ("action", "parameter")

# scheme name -> the fields of a condition it takes (noise_std may fall back to
# pg.action_noise_std); the order is that of the summary entries.
SCHEME_FIELDS: dict[str, tuple[str, ...]] = {
    "chain": ("beta",),
    "white": ("noise_std",),
    "coherent": ("noise_std", "beta"),
    "piecewise": ("n",),
    "colored": ("noise_std", "color_exponent"),
    "ou": ("noise_std", "reversion_rate"),
}
SCHEMES = tuple(SCHEME_FIELDS)
# every parameter field of a condition -> its symbol in default labels
_LABEL_SYMBOLS = {"beta": "beta", "n": "n", "noise_std": "sigma", "color_exponent": "c",
                  "reversion_rate": "kappa"}
_PARAMETER_FIELDS = tuple(_LABEL_SYMBOLS)


@dataclasses.dataclass(frozen=True)
class Condition:
    """One exploration scheme of a baseline comparison (``[[pg.conditions]]``).

    scheme: one of ``SCHEMES``: ``"chain"`` (Eq. 5, the proposed method), ``"white"``
      / ``"coherent"`` (additive Gaussian action noise, independent / AR(1) with
      coherence beta), ``"piecewise"`` (theta redrawn every n steps), ``"colored"``
      (1/f^c action noise), ``"ou"`` (Ornstein-Uhlenbeck action noise).
    beta: coherence; chain: [0, 1]; coherent: (0, 1].
    n: piecewise block length, an integer >= 1 (n >= horizon: one block).
    noise_std: action-noise standard deviation > 0 (default ``pg.action_noise_std``);
      for OU the stationary one.
    color_exponent: colored noise's c in [0, 2] (power spectral density ~ 1/f^c).
    reversion_rate: OU kappa > 0 in 1/s; the per-step correlation is exp(-kappa dt)
      with dt = ``env.dt``.
    label: the condition's coordinate in results and figures (default from the fields,
      e.g. ``"piecewise n=5"``); labels must be unique.

    A field the scheme does not take is an error, as is a missing required one.
    """

    scheme: str
    beta: float | None = None
    n: int | None = None
    noise_std: float | None = None
    color_exponent: float | None = None
    reversion_rate: float | None = None
    label: str | None = None

    def validate(self, prefix: str = "condition") -> None:
        if self.scheme not in SCHEMES:
            raise ValueError(f"{prefix}.scheme must be one of {SCHEMES}, got {self.scheme!r}")
        allowed = SCHEME_FIELDS[self.scheme]
        for name in _PARAMETER_FIELDS:
            value = getattr(self, name)
            if value is not None and name not in allowed:
                raise ValueError(f"{prefix}.{name} does not apply to scheme {self.scheme!r} "
                                 f"(its fields: {', '.join(allowed)})")
            if value is None and name in allowed and name != "noise_std":
                raise ValueError(f"{prefix}.{name} is required for scheme {self.scheme!r}")
        checks = {
            "beta": lambda v: (0.0 <= v <= 1.0, "[0, 1]") if self.scheme == "chain" else (0.0 < v <= 1.0, "(0, 1]"),
            "n": lambda v: (v >= 1, "an integer >= 1"),
            "noise_std": lambda v: (0.0 < v < float("inf"), "finite and > 0"),
            "color_exponent": lambda v: (0.0 <= v <= ex.MAX_COLOR_EXPONENT, f"[0, {ex.MAX_COLOR_EXPONENT:g}]"),
            "reversion_rate": lambda v: (0.0 < v < float("inf"), "finite and > 0 (1/s)"),
        }
        for name in allowed:
            value = getattr(self, name)
            if value is None:
                continue
            ok, allowed_range = checks[name](value)
            if not ok:
                raise ValueError(f"{prefix}.{name} must be {allowed_range} for scheme {self.scheme!r}, got {value}")
        if self.label is not None and not self.label.strip():
            raise ValueError(f"{prefix}.label must be a non-empty string")

    def values(self, action_noise_std: float) -> dict:
        """The scheme's fields with defaults filled in (noise_std), in summary order."""
        out = {}
        for name in SCHEME_FIELDS[self.scheme]:
            value = getattr(self, name)
            out[name] = action_noise_std if (name == "noise_std" and value is None) else value
        return out

    def name(self) -> str:
        """The label: ``label`` if given, else the scheme and its explicit fields."""
        if self.label is not None:
            return self.label
        parts = [f"{_LABEL_SYMBOLS[k]}={getattr(self, k):g}" for k in SCHEME_FIELDS[self.scheme]
                 if getattr(self, k) is not None]
        return " ".join([self.scheme] + parts)


@dataclasses.dataclass(frozen=True)
class PGConfig:
    """Settings of the policy-gradient learner (Sec. 2.1, 3.1).

    estimator: ``"action"`` (prefix action likelihood, the paper's) or ``"parameter"``
      (parameter-path likelihood).
    beta_switch: below this beta the action estimator uses the parameter-path scores
      (see module docstring); in [0, 1). Default 1e-6.
    param_std: Sigma_theta = param_std^2 I (the paper: 1).
    mean_init: initial value of every entry of mu (the paper: 0).
    action_noise_std: standard deviation of the action-noise baselines when a condition
      does not set ``noise_std`` (see the module docstring for the default 9.03).
    conditions: exploration schemes to compare (:class:`Condition`). Empty (default):
      the grid is beta x alpha over the chain. Given: the grid is condition x alpha,
      ``beta`` is not an axis, and each condition names its scheme and parameters.
    learn_beta: learn beta with mu (:mod:`gexplore.learned_beta`); the grid is then
      beta x alpha x beta_alpha and its ``beta`` is the initial value.
    beta_min: lower bound of the learned beta, in (0, 1): beta = beta_min +
      (1 - beta_min) sigmoid(u) with u learned.
    beta_alpha: step sizes > 0 of u (a grid axis with ``learn_beta``).
    beta_init_margin: in (0, 0.5); an initial (beta - beta_min) / (1 - beta_min) outside
      [m, 1 - m] (no finite u, e.g. beta = 1) is moved to it; metric ``beta_init_moved``.
    beta_per_parameter: one learned beta per parameter dimension (needs ``learn_beta``).
    """

    estimator: str = "action"
    beta_switch: float = 1e-6
    param_std: float = 1.0
    mean_init: float = 0.0
    action_noise_std: float = 9.03
    conditions: tuple[Condition, ...] = ()
    learn_beta: bool = False
    beta_min: float = 0.01
    beta_alpha: tuple[float, ...] = (0.01,)
    beta_init_margin: float = 0.01
    beta_per_parameter: bool = False

    def validate(self, prefix: str = "pg") -> None:
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"{prefix}.estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if not 0.0 <= self.beta_switch < 1.0:
            raise ValueError(f"{prefix}.beta_switch must lie in [0, 1), got {self.beta_switch}")
        if not self.param_std > 0.0:
            raise ValueError(f"{prefix}.param_std must be > 0, got {self.param_std}")
        if not 0.0 < self.action_noise_std < float("inf"):
            raise ValueError(f"{prefix}.action_noise_std must be finite and > 0, got {self.action_noise_std}")
        _check_learned_beta(self, prefix)
        seen = {}
        for i, cond in enumerate(self.conditions):
            if not isinstance(cond, Condition):
                raise ValueError(f"{prefix}.conditions[{i}] must be a table with a scheme, got {cond!r}")
            cond.validate(f"{prefix}.conditions[{i}]")
            label = cond.name()
            if label in seen:
                raise ValueError(f"{prefix}.conditions[{i}].label {label!r} repeats conditions[{seen[label]}]; "
                                 f"labels must be unique (set label = ...)")
            seen[label] = i


def _check_learned_beta(c: PGConfig, prefix: str) -> None:
    if not 0.0 < c.beta_min < 1.0:
        raise ValueError(f"{prefix}.beta_min must lie in (0, 1), got {c.beta_min}")
    if not 0.0 < c.beta_init_margin < 0.5:
        raise ValueError(f"{prefix}.beta_init_margin must lie in (0, 0.5), got {c.beta_init_margin}")
    if not c.beta_alpha or not all(0.0 < a < float("inf") for a in c.beta_alpha):
        raise ValueError(f"{prefix}.beta_alpha must list step sizes, each finite and > 0, got {list(c.beta_alpha)}")
    if c.beta_per_parameter and not c.learn_beta:
        raise ValueError(f"{prefix}.beta_per_parameter needs {prefix}.learn_beta = true")
    if c.learn_beta and c.conditions:
        raise ValueError(f"{prefix}.learn_beta learns the chain's beta; leave {prefix}.conditions empty")


# --------------------------------------------------------------------------- scores


def prefix_scores_cholesky(
    features: jax.Array, actions: jax.Array, mean: jax.Array, cov: jax.Array, beta: jax.Array
) -> jax.Array:
    """Prefix-score increments g (T, d) by the Cholesky form (notes §2), beta > 0.

    ``features`` S (T, d), ``actions`` a (T,), ``mean`` mu (d,), ``cov`` Sigma_theta
    (d, d). grad_mu log p(a_0..a_t | s_0..s_t) = sum_{j<=t} g_j because L is lower
    triangular and its leading blocks are the Cholesky factors of Sigma's leading blocks.
    """
    T = features.shape[0]
    sigma = (features @ cov @ features.T) * correlation_matrix(beta, T)
    return prefix_scores_gaussian(features, actions, mean, sigma)


def prefix_scores_gaussian(features: jax.Array, actions: jax.Array, mean: jax.Array,
                           action_cov: jax.Array) -> jax.Array:
    """Prefix-score increments g (T, d) of a ~ N(S mu, Sigma_a) for any positive
    definite ``action_cov`` Sigma_a (T, T) (Sec. 2.1 with the scheme's covariance).

    ``features`` S (T, d), ``actions`` a (T,), ``mean`` mu (d,). With L = chol(Sigma_a),
    z = L^{-1}(a - S mu) and G = L^{-1} S, g_j = z_j G_j and
    grad_mu log p(a_0..a_t | s_0..s_t) = sum_{j<=t} g_j.
    """
    return prefix_scores_from_cholesky(features, actions, mean, jnp.linalg.cholesky(action_cov))


def prefix_scores_from_cholesky(features: jax.Array, actions: jax.Array, mean: jax.Array,
                                chol: jax.Array) -> jax.Array:
    """:func:`prefix_scores_gaussian` given the lower Cholesky factor (T, T) of Sigma_a,
    so that a factor that does not depend on the states is computed once per batch."""
    solve = lambda b: jax.scipy.linalg.solve_triangular(chol, b, lower=True)
    z = solve(actions - features @ mean)
    G = solve(features)
    return z[:, None] * G


def prefix_scores_whitened(features: jax.Array, actions: jax.Array, mean: jax.Array,
                           whitener: jax.Array) -> jax.Array:
    """:func:`prefix_scores_gaussian` given W = L^{-1} (T, T), the inverse of the lower
    Cholesky factor of Sigma_a: z = W (a - S mu), G = W S, g_j = z_j G_j. Matrix
    products only, for a Sigma_a that is a constant of the run (see
    :func:`noise_whitener`)."""
    z = whitener @ (actions - features @ mean)
    G = whitener @ features
    return z[:, None] * G


class _KalmanCarry(NamedTuple):
    m: jax.Array  # (d,) predicted mean of theta_t given a_0..a_{t-1}
    P: jax.Array  # (d, d) its covariance
    M: jax.Array  # (d, d) sensitivity d m / d mu


def kalman_filter(
    features: jax.Array, actions: jax.Array, mean: jax.Array, cov: jax.Array, beta: jax.Array,
    *, with_floor: bool = False,
) -> tuple[jax.Array, ...]:
    """Kalman filter over the chain, returning (g (T, d), log-density increments (T,)).

    State-space form: theta_{t+1} = (1-beta) theta_t + beta mu + w_t,
    w_t ~ N(0, (2 beta - beta^2) Sigma_theta); a_t = s_t^T theta_t exactly. The
    innovation e_t = a_t - s_t^T m_t has variance S_t = s_t^T P_t s_t, and
    log p(a_0..a_t) = sum_{j<=t} log N(e_j; 0, S_j); since S_t does not depend on mu,
    g_t = e_t / S_t * s_t^T (d m_t / d mu). The covariance update uses the Joseph form,
    which keeps P symmetric positive semi-definite in floating point.

    S_t is floored at the smallest normal float of the dtype (it reaches 0 or below
    only when the action covariance is singular in floating point). With
    ``with_floor=True`` a third output, (T,) bool, says at which steps the floor acted.
    """
    beta = jnp.asarray(beta, features.dtype)
    d = mean.shape[0]
    eye = jnp.eye(d, dtype=features.dtype)
    keep = 1.0 - beta
    fresh = 2.0 * beta - beta**2
    tiny = jnp.finfo(features.dtype).tiny

    def body(c: _KalmanCarry, inputs):
        s, a = inputs
        Ps = c.P @ s
        S_raw = s @ Ps
        S = jnp.maximum(S_raw, tiny)
        e = a - s @ c.m
        sM = s @ c.M
        g = (e / S) * sM
        logp = -0.5 * (jnp.log(2.0 * jnp.pi * S) + e * e / S)
        K = Ps / S
        A = eye - jnp.outer(K, s)
        m_post = c.m + K * e
        M_post = c.M - jnp.outer(K, sM)
        P_post = A @ c.P @ A.T
        P_post = 0.5 * (P_post + P_post.T)
        nxt = _KalmanCarry(
            m=keep * m_post + beta * mean,
            P=keep**2 * P_post + fresh * cov,
            M=keep * M_post + beta * eye,
        )
        return nxt, (g, logp, S_raw < tiny)

    init = _KalmanCarry(m=mean, P=cov, M=eye)
    _, (g, logp, floored) = jax.lax.scan(body, init, (features, actions))
    return (g, logp, floored) if with_floor else (g, logp)


def prefix_scores_kalman(features, actions, mean, cov, beta) -> jax.Array:
    """Prefix-score increments g (T, d) by the Kalman filter; equal to the Cholesky form."""
    return kalman_filter(features, actions, mean, cov, beta)[0]


def prefix_scores_parameter(thetas: jax.Array, mean: jax.Array, cov: jax.Array, beta: jax.Array,
                            precision: jax.Array | None = None) -> jax.Array:
    """Increments (T, d) of grad_mu log p(theta_0..theta_t) (notes §2).

    g_0 = Sigma^{-1}(theta_0 - mu); g_j = Sigma^{-1}(theta_j - (1-beta) theta_{j-1}
    - beta mu) / (2 - beta). At beta = 0 only g_0 is non-zero: PEPG. ``precision``
    (d, d), if given, is Sigma^{-1} and replaces the solve with ``cov``.
    """
    beta = jnp.asarray(beta, thetas.dtype)
    innov = thetas[1:] - (1.0 - beta) * thetas[:-1] - beta * mean
    raw = jnp.concatenate([(thetas[0] - mean)[None], innov / (2.0 - beta)], axis=0)
    return _times_precision(raw, cov, precision)


def _times_precision(raw: jax.Array, cov: jax.Array, precision: jax.Array | None) -> jax.Array:
    """Rows of ``raw`` (T, d) times Sigma^{-1}: a solve, or a product with ``precision``."""
    if precision is None:
        return jnp.linalg.solve(cov, raw.T).T
    return raw @ precision


def gpomdp_scores(features: jax.Array, actions: jax.Array, mean: jax.Array, cov: jax.Array) -> jax.Array:
    """G(PO)MDP increments (T, d) of the marginal policy N(a; s^T mu, s^T Sigma s), beta = 1."""
    var = jnp.einsum("td,de,te->t", features, cov, features)
    return ((actions - features @ mean) / var)[:, None] * features


def pepg_scores(thetas: jax.Array, mean: jax.Array, cov: jax.Array) -> jax.Array:
    """PEPG increments (T, d): Sigma^{-1}(theta_0 - mu) at t = 0, zero after (beta = 0)."""
    first = jnp.linalg.solve(cov, thetas[0] - mean)
    return jnp.zeros_like(thetas).at[0].set(first)


def prefix_scores_ar1(features: jax.Array, actions: jax.Array, mean: jax.Array, noise_std: jax.Array,
                      rho: jax.Array) -> jax.Array:
    """Prefix-score increments g (T, d) under stationary AR(1) action noise, O(T).

    a_t = s_t^T mu + n_t with n_0 ~ N(0, sigma^2), n_{t+1} = rho n_t + sqrt(1 - rho^2)
    sigma eps_t, i.e. Sigma_a = sigma^2 rho^|j-k| (white: rho = 0; coherent: rho =
    1 - beta; OU: rho = exp(-kappa dt)); rho in [0, 1). With n_j = a_j - s_j^T mu:
    g_0 = n_0 / sigma^2 s_0 and g_j = (n_j - rho n_{j-1}) / ((1 - rho^2) sigma^2)
    (s_j - rho s_{j-1}), the Cholesky form of :func:`prefix_scores_gaussian` for this
    covariance written out. ``features`` (T, d), ``actions`` (T,), ``mean`` (d,).
    """
    rho = jnp.asarray(rho, features.dtype)
    var = jnp.asarray(noise_std, features.dtype) ** 2
    n = actions - features @ mean
    innov = n.at[1:].add(-rho * n[:-1])
    ds = features.at[1:].add(-rho * features[:-1])
    innov_var = jnp.full_like(n, (1.0 - rho**2) * var).at[0].set(var)
    return (innov / innov_var)[:, None] * ds


def prefix_scores_piecewise(thetas: jax.Array, mean: jax.Array, cov: jax.Array, n: jax.Array,
                            precision: jax.Array | None = None) -> jax.Array:
    """Block parameter-path (PEPG per block) increments (T, d), piecewise constant.

    ``thetas`` (T, d) the parameters in force, ``n`` the block length. The blocks'
    draws theta_b ~ N(mu, Sigma_theta) are independent, so
    grad_mu log p(theta_0..theta_t) = sum over blocks started by t of
    Sigma_theta^{-1}(theta_b - mu): g_j = Sigma_theta^{-1}(theta_j - mu) at j = 0, n,
    2n, ... and 0 elsewhere. n >= T gives PEPG (:func:`pepg_scores`). ``precision``
    as in :func:`prefix_scores_parameter`.
    """
    T = thetas.shape[0]
    start = jnp.mod(jnp.arange(T), jnp.asarray(n).astype(jnp.int32)) == 0
    raw = jnp.where(start[:, None], thetas - mean, 0.0)
    return _times_precision(raw, cov, precision)


def action_covariance(scheme: str, params, features: jax.Array, cov: jax.Array) -> jax.Array:
    """The (T, T) covariance Sigma_a of an episode's actions given its states under
    ``scheme`` (module docstring table). ``params``: the scheme's parameter NamedTuple
    (the chain: beta). Singular for the piecewise scheme with blocks longer than d."""
    T = features.shape[0]
    state_cov = features @ cov @ features.T
    if scheme == "chain":
        return state_cov * correlation_matrix(params, T)
    if scheme == "piecewise":
        return state_cov * ex.piecewise_correlation(params.n, T)
    var = jnp.asarray(params.noise_std, features.dtype) ** 2
    if scheme == "white":
        return var * jnp.eye(T, dtype=features.dtype)
    if scheme == "coherent":
        return var * correlation_matrix(params.beta, T).astype(features.dtype)
    if scheme == "ou":
        return var * ex.ar1_correlation(ex.ou_correlation_per_step(params), T).astype(features.dtype)
    if scheme == "colored":
        return var * ex.colored_correlation(params.color_exponent, T).astype(features.dtype)
    raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")


def noise_whitener(scheme: str, values: dict, num_steps: int, dt: float | None = None) -> np.ndarray:
    """W = chol(Sigma_a)^{-1} (T, T), float64, of an action-noise scheme's covariance,
    from its ``Condition.values`` (``dt``: the env step, for OU). Computed on the host
    once per run: Sigma_a depends on the scheme's parameters only."""
    params = scheme_params(scheme, values, jnp.float32, dt)
    features = jnp.zeros((num_steps, 1), jnp.float32)
    sigma = np.asarray(action_covariance(scheme, params, features, jnp.eye(1)), np.float64)
    chol = np.linalg.cholesky(sigma)
    return scipy.linalg.solve_triangular(chol, np.eye(num_steps), lower=True)


def scheme_scores(
    scheme: str, episodes: Episode, mean: jax.Array, cov: jax.Array, params,
    estimator: str = "action", beta_switch: float = 1e-6, *,
    precision: jax.Array | None = None, whitener: jax.Array | None = None,
) -> jax.Array:
    """Prefix-score increments (E, T, d) of a batch of episodes under ``scheme``.

    ``episodes`` holds arrays with a leading (E,) axis; ``params`` is the scheme's
    parameter NamedTuple (the chain: beta). The form per scheme is in the module
    docstring; ``estimator``/``beta_switch`` matter for the chain and piecewise only.

    Optional constants computed outside the program: ``precision`` (d, d) =
    Sigma_theta^{-1} for the parameter-path forms, ``whitener`` (T, T) = chol(Sigma_a)^{-1}
    for colored noise (:func:`noise_whitener`). Without them the linear algebra runs
    in the program (a solve; a Cholesky factorisation and triangular solves). The
    condition grid passes them: on XLA's CPU backend, batched LAPACK calls in branches
    that run concurrently can wait on each other's thread-pool work forever (seen
    with jax 0.10.2 on 2 cores), and a switch over schemes has such branches.
    """
    return scheme_scores_and_floor(scheme, episodes, mean, cov, params, estimator, beta_switch,
                                   precision=precision, whitener=whitener)[0]


def scheme_scores_and_floor(
    scheme: str, episodes: Episode, mean: jax.Array, cov: jax.Array, params,
    estimator: str = "action", beta_switch: float = 1e-6, *,
    precision: jax.Array | None = None, whitener: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """(:func:`scheme_scores` (E, T, d), the fraction () of (episode, step) Kalman
    innovations whose variance was floored: the chain's action form only, 0 for
    every other form)."""
    if scheme == "chain":
        scores, floor = jax.vmap(lambda ep: episode_scores_and_floor(ep, mean, cov, params, estimator,
                                                                     beta_switch, precision=precision))(episodes)
        return scores, jnp.mean(floor)
    scores = _other_scheme_scores(scheme, episodes, mean, cov, params, estimator, precision, whitener)
    return scores, jnp.zeros((), scores.dtype)


def _other_scheme_scores(scheme, episodes, mean, cov, params, estimator, precision, whitener):
    """:func:`scheme_scores` of every scheme but the chain."""
    per_episode = lambda fn: jax.vmap(fn)(episodes)
    dtype = episodes.features.dtype
    if scheme == "piecewise":
        block = per_episode(lambda ep: prefix_scores_piecewise(ep.thetas, mean, cov, params.n, precision))
        if estimator == "parameter":
            return block
        single = per_episode(lambda ep: gpomdp_scores(ep.features, ep.actions, mean, cov))
        return jnp.where(jnp.asarray(params.n).astype(jnp.int32) == 1, single, block)
    if scheme == "colored":
        if whitener is not None:
            return per_episode(lambda ep: prefix_scores_whitened(ep.features, ep.actions, mean, whitener))
        K = ex.colored_correlation(params.color_exponent, episodes.actions.shape[-1]).astype(dtype)
        chol = jnp.linalg.cholesky(jnp.asarray(params.noise_std, dtype) ** 2 * K)
        return per_episode(lambda ep: prefix_scores_from_cholesky(ep.features, ep.actions, mean, chol))
    rho = {"white": lambda p: 0.0, "coherent": lambda p: 1.0 - jnp.asarray(p.beta, dtype),
           "ou": ex.ou_correlation_per_step}
    if scheme in rho:
        r = jnp.asarray(rho[scheme](params), dtype)
        return per_episode(lambda ep: prefix_scores_ar1(ep.features, ep.actions, mean, params.noise_std, r))
    raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")


def uses_parameter_scores(scheme: str, params, estimator: str = "action", beta_switch: float = 1e-6) -> jax.Array:
    """() bool: whether :func:`scheme_scores` used a parameter-path form (chain below
    ``beta_switch`` or with the parameter estimator; piecewise with n >= 2 or the
    parameter estimator); never for action noise."""
    if scheme == "chain":
        return jnp.asarray((estimator == "parameter") | (jnp.asarray(params) < beta_switch))
    if scheme == "piecewise":
        return jnp.asarray((estimator == "parameter") | (jnp.asarray(params.n) >= 2))
    return jnp.asarray(False)


# ----------------------------------------------------------------------- estimator


def returns_to_go(rewards: jax.Array, baseline: jax.Array) -> jax.Array:
    """R_j = sum_{t>=j} (r_t - b_t); ``rewards`` (..., T), ``baseline`` (T,) -> (..., T)."""
    adv = rewards - baseline
    return jnp.flip(jnp.cumsum(jnp.flip(adv, -1), -1), -1)


def episode_scores(
    episode: Episode, mean: jax.Array, cov: jax.Array, beta: jax.Array, estimator: str, beta_switch: float,
    precision: jax.Array | None = None,
) -> jax.Array:
    """Prefix-score increments (T, d) of one episode under the chosen estimator
    (``precision``: optional Sigma_theta^{-1}, see :func:`prefix_scores_parameter`)."""
    return episode_scores_and_floor(episode, mean, cov, beta, estimator, beta_switch, precision)[0]


def episode_scores_and_floor(
    episode: Episode, mean: jax.Array, cov: jax.Array, beta: jax.Array, estimator: str, beta_switch: float,
    precision: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """(:func:`episode_scores` (T, d), the fraction () of the episode's steps at which
    the Kalman innovation variance was floored): 0 when the parameter-path scores are
    used, as the Kalman form is then not."""
    param = prefix_scores_parameter(episode.thetas, mean, cov, beta, precision)
    zero = jnp.zeros((), param.dtype)
    if estimator == "parameter":
        return param, zero
    action, _, floored = kalman_filter(episode.features, episode.actions, mean, cov, beta, with_floor=True)
    use_param = beta < beta_switch
    return (jnp.where(use_param, param, action),
            jnp.where(use_param, zero, jnp.mean(floored.astype(param.dtype))))


def gradient(
    episodes: Episode, mean: jax.Array, cov: jax.Array, beta: jax.Array,
    estimator: str = "action", beta_switch: float = 1e-6, precision: jax.Array | None = None,
) -> jax.Array:
    """The generalized policy gradient (Sec. 2.1) from a batch of episodes.

    ``episodes`` holds arrays with a leading (E,) axis. Baseline b_t = mean over the E
    episodes of r_t. Returns (d,): mean over episodes of sum_j g_j R_j. ``precision``
    (d, d), if given, is Sigma_theta^{-1} (saves a solve per episode).
    """
    return gradient_and_floor(episodes, mean, cov, beta, estimator, beta_switch, precision)[0]


def gradient_and_floor(
    episodes: Episode, mean: jax.Array, cov: jax.Array, beta: jax.Array,
    estimator: str = "action", beta_switch: float = 1e-6, precision: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """(:func:`gradient` (d,), the fraction () of the batch's (episode, step) Kalman
    innovations whose variance was floored; the ``health_innovation_floor`` metric)."""
    scores, floor = jax.vmap(
        lambda ep: episode_scores_and_floor(ep, mean, cov, beta, estimator, beta_switch, precision))(episodes)
    return gradient_from_scores(scores, episodes.rewards), jnp.mean(floor)


def gradient_from_scores(scores: jax.Array, rewards: jax.Array) -> jax.Array:
    """mean_e sum_j g_ej R_ej (d,) from scores (E, T, d) and rewards (E, T), with the
    per-step baseline b_t = mean_e r_et and R_ej = sum_{t>=j} (r_et - b_t)."""
    baseline = jnp.mean(rewards, axis=0)
    R = returns_to_go(rewards, baseline)
    return jnp.mean(jnp.einsum("etd,et->ed", scores, R), axis=0)


def scheme_gradient(
    scheme: str, episodes: Episode, mean: jax.Array, cov: jax.Array, params,
    estimator: str = "action", beta_switch: float = 1e-6,
) -> jax.Array:
    """The policy gradient (d,) of Sec. 2.1 for any scheme (``gradient`` for the chain)."""
    return gradient_from_scores(scheme_scores(scheme, episodes, mean, cov, params, estimator, beta_switch),
                                episodes.rewards)


# ------------------------------------------------------------------------ learner


class PGState(NamedTuple):
    """Carry of one trial: ``mean`` (d,), optax state, and the trial's PRNG key."""

    mean: jax.Array
    opt_state: optax.OptState
    key: jax.Array


def optimizer(alpha):
    """optax SGD with the step size ``alpha`` injected (traced); ascent: updates from -grad."""
    return optax.inject_hyperparams(optax.sgd)(learning_rate=alpha)


# ------------------------------------------------------------- conditions


def scheme_sampler(scheme: str, horizon: int) -> ex.ExplorationScheme:
    """The :class:`~gexplore.exploration.ExplorationScheme` of a scheme name."""
    samplers = {
        "chain": ex.beta_chain, "white": ex.white_noise, "coherent": ex.coherent_noise,
        "piecewise": ex.piecewise_constant, "ou": ex.ou_noise,
    }
    if scheme == "colored":
        return ex.colored_noise(horizon)
    if scheme not in samplers:
        raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
    return samplers[scheme]


# Valid stand-in values for the parameters of a scheme in the rows of other schemes.
_STAND_IN = {"beta": 1.0, "n": 1, "noise_std": 1.0, "color_exponent": 0.0, "reversion_rate": 1.0}


def scheme_params(scheme: str, values: dict, dtype=jnp.float32, dt: float | None = None):
    """The parameter pytree of ``scheme`` from ``Condition.values`` (the chain: beta).

    ``dt`` (the env's step in s) is needed by the OU scheme only.
    """
    f = lambda name: jnp.asarray(values[name], dtype)
    if scheme == "chain":
        return f("beta")
    if scheme == "white":
        return ex.WhiteNoiseParams(f("noise_std"))
    if scheme == "coherent":
        return ex.CoherentNoiseParams(f("noise_std"), f("beta"))
    if scheme == "piecewise":
        return ex.PiecewiseParams(jnp.asarray(values["n"], jnp.int32))
    if scheme == "colored":
        return ex.ColoredNoiseParams(f("noise_std"), f("color_exponent"))
    if scheme == "ou":
        if dt is None:
            raise ValueError("scheme 'ou' needs the env's time step (env.dt)")
        return ex.OUParams(f("noise_std"), f("reversion_rate"), jnp.asarray(dt, dtype))
    raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")


class ConditionSet(NamedTuple):
    """The conditions of ``pg.conditions`` as one switch over the schemes present.

    labels: (C,) condition labels. kinds: the distinct schemes, in order of first use.
    scheme: :func:`~gexplore.exploration.switch_scheme` over them. params(c): the
    :class:`~gexplore.exploration.SwitchParams` of condition index c (a traced int32),
    selected from constant per-condition tables. scores(episodes, mean, c): (E, T, d)
    prefix scores of condition c's scheme (:func:`scheme_scores`) with the covariance
    Sigma_theta given to :func:`condition_set`; scores_and_floor(episodes, mean, c):
    those scores and the floored-innovation fraction of
    :func:`scheme_scores_and_floor`. used_parameter(c): () bool, as
    :func:`uses_parameter_scores`. The constant linear algebra (Sigma_theta^{-1}, the
    colored noise's whitening factors) is done on the host when the set is built.
    """

    labels: tuple[str, ...]
    kinds: tuple[str, ...]
    scheme: ex.ExplorationScheme
    params: Callable
    scores: Callable
    used_parameter: Callable
    scores_and_floor: Callable


def condition_set(cfg, cov: jax.Array, dtype=jnp.float32) -> ConditionSet:
    """Builds the :class:`ConditionSet` of ``cfg.pg.conditions`` (non-empty) for the
    parameter covariance ``cov`` Sigma_theta (d, d), a concrete array."""
    pg = cfg.pg
    conditions = pg.conditions
    kinds = tuple(dict.fromkeys(c.scheme for c in conditions))
    dt = getattr(cfg.env, "dt", None)
    index = jnp.asarray([kinds.index(c.scheme) for c in conditions], jnp.int32)
    tables = []
    for kind in kinds:
        rows = [scheme_params(kind, c.values(pg.action_noise_std) if c.scheme == kind
                              else {k: _STAND_IN[k] for k in SCHEME_FIELDS[kind]}, dtype, dt)
                for c in conditions]
        tables.append(jax.tree.map(lambda *xs: jnp.stack(xs), *rows))
    tables = tuple(tables)
    precision = jnp.asarray(np.linalg.inv(np.asarray(cov, np.float64)), dtype)
    whiteners = None
    if "colored" in kinds:  # (C, T, T); identity in the rows of other schemes
        whiteners = jnp.asarray(np.stack([
            noise_whitener("colored", c.values(pg.action_noise_std), cfg.horizon, dt) if c.scheme == "colored"
            else np.eye(cfg.horizon) for c in conditions]), dtype)

    def params(c) -> ex.SwitchParams:
        return ex.SwitchParams(index=index[c], params=tuple(jax.tree.map(lambda a: a[c], t) for t in tables))

    def scores_and_floor(episodes, mean, c):
        sp = params(c)
        whitener = None if whiteners is None else whiteners[c]
        branches = [
            (lambda i: lambda: scheme_scores_and_floor(kinds[i], episodes, mean, cov, sp.params[i], pg.estimator,
                                                       pg.beta_switch, precision=precision, whitener=whitener))(i)
            for i in range(len(kinds))
        ]
        return jax.lax.switch(sp.index, branches)

    def scores(episodes, mean, c):
        return scores_and_floor(episodes, mean, c)[0]

    def used_parameter(c):
        sp = params(c)
        flags = [uses_parameter_scores(k, sp.params[i], pg.estimator, pg.beta_switch) for i, k in enumerate(kinds)]
        return jnp.stack(flags)[sp.index]

    union = ex.switch_scheme(tuple(scheme_sampler(k, cfg.horizon) for k in kinds))
    return ConditionSet(labels=tuple(c.name() for c in conditions), kinds=kinds, scheme=union, params=params,
                        scores=scores, used_parameter=used_parameter, scores_and_floor=scores_and_floor)


def init_state(key: jax.Array, mean: jax.Array, alpha) -> PGState:
    """The carry of a trial that starts at ``mean`` (d,) with step size ``alpha``."""
    return PGState(mean=mean, opt_state=optimizer(jnp.asarray(alpha, mean.dtype)).init(mean), key=key)


def update(state: PGState, key: jax.Array, episodes: Episode, grad: jax.Array, alpha, *,
           used_parameter=False, innovation_floor=0.0) -> tuple[PGState, dict]:
    """One gradient-ascent step mu <- mu + alpha ``grad`` and the iteration's metrics.

    ``episodes`` (leading (E,) axis) are the iteration's episodes, ``grad`` (d,) their
    gradient (:func:`gradient_and_floor`), ``key`` the carry's next PRNG key;
    ``used_parameter`` and ``innovation_floor`` are passed through to the metrics.
    A ``grad`` with any NaN or inf entry is not applied: mu stays as it is, the
    iteration's ``health_nonfinite_grad`` is 1.0 and its ``grad_norm`` is the norm of
    the finite entries. Metrics (each a scalar): ``reward``, ``return``,
    ``grad_norm``, ``rms_action_diff``, ``used_parameter_scores``,
    ``health_nonfinite_grad``, ``health_innovation_floor`` (module docstring).
    """
    dtype = state.mean.dtype
    finite_entries = jnp.isfinite(grad)
    finite = jnp.all(finite_entries)
    step = jnp.where(finite, grad, 0.0)
    updates, opt_state = optimizer(alpha).update(-step, state.opt_state, state.mean)
    mean = optax.apply_updates(state.mean, updates)
    diffs = jnp.diff(episodes.actions, axis=-1)
    metrics = {
        "reward": jnp.mean(episodes.rewards),
        "return": jnp.mean(jnp.sum(episodes.rewards, axis=-1)),
        "grad_norm": jnp.linalg.norm(jnp.where(finite_entries, grad, 0.0)),
        "rms_action_diff": jnp.sqrt(jnp.mean(diffs**2)),
        "used_parameter_scores": jnp.asarray(used_parameter, dtype),
        "health_nonfinite_grad": 1.0 - finite.astype(dtype),
        "health_innovation_floor": jnp.asarray(innovation_floor, dtype),
    }
    return PGState(mean=mean, opt_state=opt_state, key=key), metrics


def _condition_index(hyper) -> jax.Array:
    return jnp.round(hyper["condition"]).astype(jnp.int32)


def parameter_covariance(pg: PGConfig, d: int, dtype):
    """(Sigma_theta, its Cholesky factor, its inverse), each (d, d), computed on the host.

    Sigma_theta is a constant of the experiment; factorising it once here keeps every
    LAPACK call out of the compiled time and iteration loops.
    """
    cov = (pg.param_std**2) * np.eye(d)
    return (jnp.asarray(cov, dtype), jnp.asarray(np.linalg.cholesky(cov), dtype),
            jnp.asarray(np.linalg.inv(cov), dtype))


def make_experiment(cfg) -> Experiment:
    """The Fig. 1a experiment of one trial as an :class:`Experiment` (axes beta, alpha).

    With ``cfg.pg.conditions`` (Fig. 1b) the axes are ("condition", "alpha"):
    ``hyper["condition"]`` is the index of a condition, whose scheme and parameters are
    selected inside the program (:class:`ConditionSet`), so the whole comparison is one
    compiled program; ``coords`` gives the labels and ``condition_fields`` the scheme
    and its parameters for the summary. The metrics are the same in both cases.

    ``cfg`` is a :class:`gexplore.config.Config` with ``learner == "pg"``. Each iteration
    samples ``cfg.episodes`` episodes of ``cfg.horizon`` steps with the current mean,
    estimates the gradient and takes one optax step. Metrics per iteration:
    ``reward`` (average reward per step of the iteration's episodes), ``return``
    (average episode return), ``grad_norm``, ``rms_action_diff`` (root-mean-square of
    a_{t+1} - a_t), ``used_parameter_scores`` (0/1), and the health measures
    ``health_nonfinite_grad`` (0/1: the step was skipped) and
    ``health_innovation_floor`` (fraction of floored Kalman innovations); see
    :func:`update` and the module docstring. With ``cfg.pg.learn_beta`` the learner of
    :mod:`gexplore.learned_beta` (axes beta, alpha, beta_alpha; beta learned).
    """
    from gexplore.config import make_env

    env = make_env(cfg)
    pg = cfg.pg
    dtype = jnp.float64 if cfg.x64 else jnp.float32
    d = env.observation_size
    cov, scale_tril, precision = parameter_covariance(pg, d, dtype)

    def init(key, hyper):
        return init_state(key, jnp.full((d,), pg.mean_init, dtype), hyper["alpha"])

    if pg.conditions:
        return _condition_experiment(cfg, env, init, cov, dtype)
    if pg.learn_beta:
        from gexplore.learned_beta import make_experiment as learned

        return learned(cfg, env, cov, dtype)

    def iteration(state: PGState, hyper):
        beta = jnp.asarray(hyper["beta"], dtype)
        key, sample_key = jax.random.split(state.key)
        keys = jax.random.split(sample_key, cfg.episodes)
        episodes = jax.vmap(lambda k: rollout(env, k, beta, state.mean, cov, cfg.horizon,
                                              scale_tril=scale_tril))(keys)
        grad, floor = gradient_and_floor(episodes, state.mean, cov, beta, pg.estimator, pg.beta_switch, precision)
        used = (pg.estimator == "parameter") | (beta < pg.beta_switch)
        return update(state, key, episodes, grad, hyper["alpha"], used_parameter=used, innovation_floor=floor)

    return at_full_precision(
        Experiment(axes=("beta", "alpha"), init=init, iteration=iteration, num_iterations=cfg.iterations))


def _condition_experiment(cfg, env, init, cov, dtype) -> Experiment:
    conds = condition_set(cfg, cov, dtype)
    scale_tril = jnp.asarray(np.linalg.cholesky(np.asarray(cov, np.float64)), dtype)
    pg = cfg.pg

    def iteration(state: PGState, hyper):
        c = _condition_index(hyper)
        params = conds.params(c)
        key, sample_key = jax.random.split(state.key)
        keys = jax.random.split(sample_key, cfg.episodes)
        episodes = jax.vmap(
            lambda k: rollout(env, k, params, state.mean, cov, cfg.horizon, scheme=conds.scheme,
                              scale_tril=scale_tril))(keys)
        scores, floor = conds.scores_and_floor(episodes, state.mean, c)
        grad = gradient_from_scores(scores, episodes.rewards)
        return update(state, key, episodes, grad, hyper["alpha"], used_parameter=conds.used_parameter(c),
                      innovation_floor=floor)

    def condition_fields(index: dict) -> dict:
        cond = pg.conditions[index["condition"]]
        return {"scheme": cond.scheme, **cond.values(pg.action_noise_std)}

    return at_full_precision(Experiment(axes=("condition", "alpha"), init=init, iteration=iteration,
                                        num_iterations=cfg.iterations, coords={"condition": conds.labels},
                                        condition_fields=condition_fields))


def env_steps_per_iteration(cfg) -> int:
    """Env steps one trial takes per iteration."""
    return cfg.episodes * cfg.horizon


# the Fig. 2 analysis and the summary extras, which the sweep finds on this module
from gexplore.pg_analysis import analysis, initial_policy_positions, summary_fields  # noqa: E402,F401
