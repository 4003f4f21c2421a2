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
pinned down), and at beta = 0 it is singular. For beta < ``beta_switch`` the
``"action"`` estimator therefore uses the parameter-path scores instead, which at
beta = 0 are exactly PEPG with the correct Sigma_theta^{-1} (the paper's Lambda^{-1}
(theta_0 - mu) is the same only for unit covariance). The threshold is a config field;
per iteration, ``metrics["used_parameter_scores"]`` says which form was used and
``metrics["nonfinite_grad"]`` flags a non-finite gradient, in which case mu is left
unchanged for that iteration rather than poisoned with NaN.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from gexplore.experiment import Experiment
from gexplore.exploration import correlation_matrix
from gexplore.rollout import Episode, rollout

ESTIMATORS = ("action", "parameter")


@dataclasses.dataclass(frozen=True)
class PGConfig:
    """Settings of the policy-gradient learner (Sec. 2.1, 3.1).

    estimator: ``"action"`` (prefix action likelihood, the paper's) or ``"parameter"``
      (parameter-path likelihood).
    beta_switch: below this beta the action estimator uses the parameter-path scores
      (see module docstring); in [0, 1).
    param_std: Sigma_theta = param_std^2 I (the paper: 1).
    mean_init: initial value of every entry of mu (the paper: 0).
    """

    estimator: str = "action"
    beta_switch: float = 1e-3
    param_std: float = 1.0
    mean_init: float = 0.0

    def validate(self, prefix: str = "pg") -> None:
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"{prefix}.estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if not 0.0 <= self.beta_switch < 1.0:
            raise ValueError(f"{prefix}.beta_switch must lie in [0, 1), got {self.beta_switch}")
        if not self.param_std > 0.0:
            raise ValueError(f"{prefix}.param_std must be > 0, got {self.param_std}")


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
    chol = jnp.linalg.cholesky(sigma)
    solve = lambda b: jax.scipy.linalg.solve_triangular(chol, b, lower=True)
    z = solve(actions - features @ mean)
    G = solve(features)
    return z[:, None] * G


class _KalmanCarry(NamedTuple):
    m: jax.Array  # (d,) predicted mean of theta_t given a_0..a_{t-1}
    P: jax.Array  # (d, d) its covariance
    M: jax.Array  # (d, d) sensitivity d m / d mu


def kalman_filter(
    features: jax.Array, actions: jax.Array, mean: jax.Array, cov: jax.Array, beta: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Kalman filter over the chain, returning (g (T, d), log-density increments (T,)).

    State-space form: theta_{t+1} = (1-beta) theta_t + beta mu + w_t,
    w_t ~ N(0, (2 beta - beta^2) Sigma_theta); a_t = s_t^T theta_t exactly. The
    innovation e_t = a_t - s_t^T m_t has variance S_t = s_t^T P_t s_t, and
    log p(a_0..a_t) = sum_{j<=t} log N(e_j; 0, S_j); since S_t does not depend on mu,
    g_t = e_t / S_t * s_t^T (d m_t / d mu). The covariance update uses the Joseph form,
    which keeps P symmetric positive semi-definite in floating point.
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
        S = jnp.maximum(s @ Ps, tiny)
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
        return nxt, (g, logp)

    init = _KalmanCarry(m=mean, P=cov, M=eye)
    _, (g, logp) = jax.lax.scan(body, init, (features, actions))
    return g, logp


def prefix_scores_kalman(features, actions, mean, cov, beta) -> jax.Array:
    """Prefix-score increments g (T, d) by the Kalman filter; equal to the Cholesky form."""
    return kalman_filter(features, actions, mean, cov, beta)[0]


def prefix_scores_parameter(thetas: jax.Array, mean: jax.Array, cov: jax.Array, beta: jax.Array) -> jax.Array:
    """Increments (T, d) of grad_mu log p(theta_0..theta_t) (notes §2).

    g_0 = Sigma^{-1}(theta_0 - mu); g_j = Sigma^{-1}(theta_j - (1-beta) theta_{j-1}
    - beta mu) / (2 - beta). At beta = 0 only g_0 is non-zero: PEPG.
    """
    beta = jnp.asarray(beta, thetas.dtype)
    innov = thetas[1:] - (1.0 - beta) * thetas[:-1] - beta * mean
    raw = jnp.concatenate([(thetas[0] - mean)[None], innov / (2.0 - beta)], axis=0)
    return jnp.linalg.solve(cov, raw.T).T


def gpomdp_scores(features: jax.Array, actions: jax.Array, mean: jax.Array, cov: jax.Array) -> jax.Array:
    """G(PO)MDP increments (T, d) of the marginal policy N(a; s^T mu, s^T Sigma s), beta = 1."""
    var = jnp.einsum("td,de,te->t", features, cov, features)
    return ((actions - features @ mean) / var)[:, None] * features


def pepg_scores(thetas: jax.Array, mean: jax.Array, cov: jax.Array) -> jax.Array:
    """PEPG increments (T, d): Sigma^{-1}(theta_0 - mu) at t = 0, zero after (beta = 0)."""
    first = jnp.linalg.solve(cov, thetas[0] - mean)
    return jnp.zeros_like(thetas).at[0].set(first)


# ----------------------------------------------------------------------- estimator


def returns_to_go(rewards: jax.Array, baseline: jax.Array) -> jax.Array:
    """R_j = sum_{t>=j} (r_t - b_t); ``rewards`` (..., T), ``baseline`` (T,) -> (..., T)."""
    adv = rewards - baseline
    return jnp.flip(jnp.cumsum(jnp.flip(adv, -1), -1), -1)


def episode_scores(
    episode: Episode, mean: jax.Array, cov: jax.Array, beta: jax.Array, estimator: str, beta_switch: float
) -> jax.Array:
    """Prefix-score increments (T, d) of one episode under the chosen estimator."""
    param = prefix_scores_parameter(episode.thetas, mean, cov, beta)
    if estimator == "parameter":
        return param
    action = prefix_scores_kalman(episode.features, episode.actions, mean, cov, beta)
    return jnp.where(beta < beta_switch, param, action)


def gradient(
    episodes: Episode, mean: jax.Array, cov: jax.Array, beta: jax.Array,
    estimator: str = "action", beta_switch: float = 1e-3,
) -> jax.Array:
    """The generalized policy gradient (Sec. 2.1) from a batch of episodes.

    ``episodes`` holds arrays with a leading (E,) axis. Baseline b_t = mean over the E
    episodes of r_t. Returns (d,): mean over episodes of sum_j g_j R_j.
    """
    scores = jax.vmap(lambda ep: episode_scores(ep, mean, cov, beta, estimator, beta_switch))(episodes)
    baseline = jnp.mean(episodes.rewards, axis=0)
    R = returns_to_go(episodes.rewards, baseline)
    return jnp.mean(jnp.einsum("etd,et->ed", scores, R), axis=0)


# ------------------------------------------------------------------------ learner


class PGState(NamedTuple):
    """Carry of one trial: ``mean`` (d,), optax state, and the trial's PRNG key."""

    mean: jax.Array
    opt_state: optax.OptState
    key: jax.Array


def _optimizer(alpha):
    # Gradient *ascent*: optax.sgd descends, so updates are computed from -grad.
    return optax.inject_hyperparams(optax.sgd)(learning_rate=alpha)


def make_experiment(cfg) -> Experiment:
    """The Fig. 1a experiment of one trial as an :class:`Experiment` (axes beta, alpha).

    ``cfg`` is a :class:`gexplore.config.Config` with ``learner == "pg"``. Each iteration
    samples ``cfg.episodes`` episodes of ``cfg.horizon`` steps with the current mean,
    estimates the gradient and takes one optax step. Metrics per iteration:
    ``reward`` (average reward per step of the iteration's episodes), ``return``
    (average episode return), ``grad_norm``, ``rms_action_diff`` (root-mean-square of
    a_{t+1} - a_t), ``used_parameter_scores`` and ``nonfinite_grad`` (0/1 flags).
    """
    from gexplore.config import make_env

    env = make_env(cfg)
    pg = cfg.pg
    dtype = jnp.float64 if cfg.x64 else jnp.float32
    d = env.observation_size
    cov = (pg.param_std**2) * jnp.eye(d, dtype=dtype)

    def init(key, hyper):
        mean = jnp.full((d,), pg.mean_init, dtype)
        opt_state = _optimizer(jnp.asarray(hyper["alpha"], dtype)).init(mean)
        return PGState(mean=mean, opt_state=opt_state, key=key)

    def iteration(state: PGState, hyper):
        beta = jnp.asarray(hyper["beta"], dtype)
        key, sample_key = jax.random.split(state.key)
        keys = jax.random.split(sample_key, cfg.episodes)
        episodes = jax.vmap(lambda k: rollout(env, k, beta, state.mean, cov, cfg.horizon))(keys)
        grad = gradient(episodes, state.mean, cov, beta, pg.estimator, pg.beta_switch)
        finite = jnp.all(jnp.isfinite(grad))
        safe_grad = jnp.where(finite, grad, 0.0)
        updates, opt_state = _optimizer(hyper["alpha"]).update(-safe_grad, state.opt_state, state.mean)
        mean = optax.apply_updates(state.mean, updates)
        diffs = jnp.diff(episodes.actions, axis=-1)
        metrics = {
            "reward": jnp.mean(episodes.rewards),
            "return": jnp.mean(jnp.sum(episodes.rewards, axis=-1)),
            "grad_norm": jnp.linalg.norm(safe_grad),
            "rms_action_diff": jnp.sqrt(jnp.mean(diffs**2)),
            "used_parameter_scores": jnp.asarray(
                (pg.estimator == "parameter") | (beta < pg.beta_switch), dtype),
            "nonfinite_grad": 1.0 - finite.astype(dtype),
        }
        return PGState(mean=mean, opt_state=opt_state, key=key), metrics

    return Experiment(axes=("beta", "alpha"), init=init, iteration=iteration, num_iterations=cfg.iterations)


def initial_policy_positions(cfg, key: jax.Array, beta: jax.Array, num_episodes: int) -> jax.Array:
    """Positions x_t (num_episodes, T) under the initial policy (mu = mean_init), Fig. 2."""
    from gexplore.config import make_env

    env = make_env(cfg)
    dtype = jnp.float64 if cfg.x64 else jnp.float32
    d = env.observation_size
    mean = jnp.full((d,), cfg.pg.mean_init, dtype)
    cov = (cfg.pg.param_std**2) * jnp.eye(d, dtype=dtype)
    keys = jax.random.split(key, num_episodes)
    eps = jax.vmap(lambda k: rollout(env, k, jnp.asarray(beta, dtype), mean, cov, cfg.horizon))(keys)
    return eps.obs[..., 0]


def env_steps_per_iteration(cfg) -> int:
    """Env steps one trial takes per iteration."""
    return cfg.episodes * cfg.horizon


def analysis(cfg, key: jax.Array) -> dict:
    """Exploration under the initial policy (Fig. 2), as labelled arrays.

    ``x_std_initial`` (beta, trial, step): standard deviation over
    ``cfg.analysis.episodes`` episodes of the position x_t, per beta and trial;
    ``x_examples`` (beta, path, step): ``cfg.analysis.example_paths`` trajectories of x
    for each of ``cfg.analysis.example_betas``. Trial k uses fold_in(key, k).
    """
    import numpy as np

    from gexplore.results import LabelledArray

    dtype = np.float64 if cfg.x64 else np.float32
    betas = jnp.asarray(cfg.beta, dtype)
    trial_keys = jax.vmap(lambda t: jax.random.fold_in(key, t))(jnp.arange(cfg.trials))

    @jax.jit
    def spread(betas, trial_keys):
        per = lambda b, k: jnp.std(initial_policy_positions(cfg, k, b, cfg.analysis.episodes), axis=0)
        return jax.vmap(lambda b: jax.vmap(lambda k: per(b, k))(trial_keys))(betas)

    example_betas = jnp.asarray(cfg.analysis.example_betas, dtype)
    example_key = jax.random.fold_in(key, cfg.trials)
    examples = jax.jit(jax.vmap(lambda b: initial_policy_positions(cfg, example_key, b, cfg.analysis.example_paths)))(
        example_betas)
    steps = np.arange(cfg.horizon)
    return {
        "x_std_initial": LabelledArray(np.asarray(spread(betas, trial_keys)), ("beta", "trial", "step"),
                                       {"beta": np.asarray(cfg.beta), "trial": np.arange(cfg.trials), "step": steps}),
        "x_examples": LabelledArray(np.asarray(examples), ("beta", "path", "step"),
                                    {"beta": np.asarray(cfg.analysis.example_betas),
                                     "path": np.arange(cfg.analysis.example_paths), "step": steps}),
    }
