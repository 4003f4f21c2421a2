"""Likelihood-ratio scores of the exploration schemes and the gradient estimator (Sec. 2.1).

The scores of every scheme of :mod:`gexplore.pg` (the beta chain's exact action
likelihood in its Cholesky, whitened and Kalman forms; the parameter-path form; PEPG,
G(PO)MDP; AR(1), piecewise-constant and other noise; the smooth chain's, from
:mod:`gexplore.processes.smooth_chain`) and the estimator that turns
episodes into a gradient (returns to go against a per-step baseline). Derivations are in
``docs/PG.md``; :mod:`gexplore.pg` offers these names.

Several actions. ``actions`` (T,) is one output; (T, A) are A outputs of the policy
a = phi(s)^T Theta (:mod:`gexplore.core.policies`), with ``mean`` (P,) = vec(M) and a
parameter covariance (P, P) that is block diagonal over outputs (the PG's
param_std^2 I, so by construction). Then the outputs'
action sequences are independent, the log-likelihood is the sum of the outputs'
log-likelihoods, and the action-form scores are computed per output
(:func:`over_outputs`) and stacked in vec(Theta) order, (T, P). The parameter-path
forms (PEPG, piecewise) work on vec(Theta) directly, with the full covariance.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gexplore import processes as ex
from gexplore.processes import smooth_chain as smooth
from gexplore.processes.chain import correlation_matrix
from gexplore.numerics.kalman import chain_filter, chain_filter_step, filter_over_outputs
from gexplore.numerics.linalg import join_outputs, output_blocks
from gexplore.core.rollout import Observer, Rollouts

# scheme name -> the fields of a condition it takes (noise_std may fall back to
# pg.action_noise_std); the order is that of the summary entries.
SCHEME_FIELDS: dict[str, tuple[str, ...]] = {
    "chain": ("beta",),
    "white": ("noise_std",),
    "coherent": ("noise_std", "beta"),
    "piecewise": ("n",),
    "colored": ("noise_std", "color_exponent"),
    "ou": ("noise_std", "reversion_rate"),
    "smooth_chain": ("beta",),
}
SCHEMES = tuple(SCHEME_FIELDS)


# --------------------------------------------------------------------------- outputs


def over_outputs(score, actions: jax.Array, mean: jax.Array, *blocks):
    """``score(a (T,), mu (F,), *blocks)`` -> (T, F) applied per action output, joined.

    ``actions`` (T,) or (T, A); ``mean`` (P,) = vec(M), P = F A. Each of ``blocks`` is
    either a (P, P) matrix over vec(Theta), of which output k gets its (F, F) diagonal
    block (:func:`gexplore.core.policies.output_blocks`), or a scalar / (A,) vector, of which
    output k gets entry k. Returns (T, P): output k's scores in columns k F .. (k+1) F - 1
    (vec(Theta) order). With one output (A = 1 or actions (T,)) ``score`` is called once
    on the arrays as given.
    """
    if actions.ndim == 2 and actions.shape[-1] == 1:
        actions = actions[:, 0]
    if actions.ndim == 1:
        blocks = tuple(jnp.reshape(b, ()) if jnp.ndim(b) == 1 else b for b in blocks)
        return score(actions, mean, *blocks)
    A = actions.shape[-1]
    per = tuple(output_blocks(b, A) if jnp.ndim(b) == 2 else jnp.broadcast_to(jnp.asarray(b), (A,))
                for b in blocks)
    out = jax.vmap(score, in_axes=(1, 0) + (0,) * len(per))(actions, mean.reshape(A, -1), *per)
    return join_outputs(out)


# --------------------------------------------------------------------------- scores


def prefix_scores_cholesky(
    features: jax.Array, actions: jax.Array, mean: jax.Array, cov: jax.Array, beta: jax.Array
) -> jax.Array:
    """Prefix-score increments g (T, d) by the Cholesky form (notes §2), beta > 0.

    ``features`` S (T, d), ``actions`` a (T,), ``mean`` mu (d,), ``cov`` Sigma_theta
    (d, d). grad_mu log p(a_0..a_t | s_0..s_t) = sum_{j<=t} g_j because L is lower
    triangular and its leading blocks are the Cholesky factors of Sigma's leading blocks.
    ``actions`` (T, A) with ``mean`` (P,), ``cov`` (P, P): per output, (T, P) (module
    docstring).
    """
    corr = correlation_matrix(beta, features.shape[0])

    def one(a, mu, c):
        return prefix_scores_gaussian(features, a, mu, (features @ c @ features.T) * corr)

    return over_outputs(one, actions, mean, cov)


def prefix_scores_gaussian(features: jax.Array, actions: jax.Array, mean: jax.Array,
                           action_cov: jax.Array) -> jax.Array:
    """Prefix-score increments g (T, d) of a ~ N(S mu, Sigma_a) for any positive
    definite ``action_cov`` Sigma_a (T, T) (Sec. 2.1 with the scheme's covariance).

    ``features`` S (T, d), ``actions`` a (T,), ``mean`` mu (d,). With L = chol(Sigma_a),
    z = L^{-1}(a - S mu) and G = L^{-1} S, g_j = z_j G_j and
    grad_mu log p(a_0..a_t | s_0..s_t) = sum_{j<=t} g_j. ``actions`` (T, A) with
    ``mean`` (P,): A independent outputs with the same Sigma_a, scores (T, P).
    """
    return prefix_scores_from_cholesky(features, actions, mean, jnp.linalg.cholesky(action_cov))


def prefix_scores_from_cholesky(features: jax.Array, actions: jax.Array, mean: jax.Array,
                                chol: jax.Array) -> jax.Array:
    """:func:`prefix_scores_gaussian` given the lower Cholesky factor (T, T) of Sigma_a,
    so that a factor that does not depend on the states is computed once per batch."""
    solve = lambda b: jax.scipy.linalg.solve_triangular(chol, b, lower=True)
    G = solve(features)
    return over_outputs(lambda a, mu: solve(a - features @ mu)[:, None] * G, actions, mean)


def prefix_scores_whitened(features: jax.Array, actions: jax.Array, mean: jax.Array,
                           whitener: jax.Array) -> jax.Array:
    """:func:`prefix_scores_gaussian` given W = L^{-1} (T, T), the inverse of the lower
    Cholesky factor of Sigma_a: z = W (a - S mu), G = W S, g_j = z_j G_j. Matrix
    products only, for a Sigma_a that is a constant of the run (see
    :func:`noise_whitener`)."""
    G = whitener @ features
    return over_outputs(lambda a, mu: (whitener @ (a - features @ mu))[:, None] * G, actions, mean)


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

    ``actions`` (T, A), ``mean`` (P,), ``cov`` (P, P): one filter per output on its
    block (module docstring); g (T, P) in vec(Theta) order, the log-density increments
    summed over outputs, the floor flag set where it acted for any output.
    """
    g, logp, floored = filter_over_outputs(chain_filter, features, actions, mean, cov, beta)
    return (g, logp, floored) if with_floor else (g, logp)


def kalman_observer(mean: jax.Array, cov: jax.Array, beta: jax.Array, action_size: int = 1) -> Observer:
    """:func:`kalman_filter` as a :class:`gexplore.core.rollout.Observer`: the filter runs in
    the rollout's own time loop. Per step it outputs (g (P,), floored () bool), the
    prefix-score increment and the floor flag of :func:`kalman_filter` (which gives the
    same numbers from the finished episode). ``mean`` (P,), ``cov`` (P, P) block
    diagonal over the ``action_size`` outputs (one filter per output, module docstring).
    """
    if action_size == 1:
        init, step = chain_filter_step(mean, cov, beta)

        def observe(c, row):
            c, (g, _, floored) = step(c, (row.features, jnp.reshape(row.actions, ())))
            return c, (g, floored)

        return Observer(init, observe)
    means, covs = mean.reshape(action_size, -1), output_blocks(cov, action_size)
    init = jax.vmap(lambda m, c: chain_filter_step(m, c, beta)[0])(means, covs)

    def observe(c, row):
        def one(ci, m, cv, a):
            return chain_filter_step(m, cv, beta)[1](ci, (row.features, a))

        c, (g, _, floored) = jax.vmap(one)(c, means, covs, row.actions)
        return c, (g.reshape(-1), jnp.any(floored))

    return Observer(init, observe)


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
    """G(PO)MDP increments (T, d) of the marginal policy N(a; s^T mu, s^T Sigma s), beta = 1
    (per output for ``actions`` (T, A): (T, P))."""

    def one(a, mu, c):
        var = jnp.einsum("td,de,te->t", features, c, features)
        return ((a - features @ mu) / var)[:, None] * features

    return over_outputs(one, actions, mean, cov)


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
    covariance written out. ``features`` (T, d), ``actions`` (T,), ``mean`` (d,); or
    ``actions`` (T, A), ``mean`` (P,) and ``noise_std`` () or (A,): per output, (T, P).
    """
    rho = jnp.asarray(rho, features.dtype)
    ds = features.at[1:].add(-rho * features[:-1])

    def one(a, mu, std):
        var = jnp.asarray(std, features.dtype) ** 2
        n = a - features @ mu
        innov = n.at[1:].add(-rho * n[:-1])
        innov_var = jnp.full_like(n, (1.0 - rho**2) * var).at[0].set(var)
        return (innov / innov_var)[:, None] * ds

    return over_outputs(one, actions, mean, jnp.asarray(noise_std, features.dtype))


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
    if scheme == "smooth_chain":
        return state_cov * smooth.correlation_matrix(params.beta, T).astype(features.dtype)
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



def scheme_scores(
    scheme: str, episodes: Rollouts, mean: jax.Array, cov: jax.Array, params,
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
    scheme: str, episodes: Rollouts, mean: jax.Array, cov: jax.Array, params,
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
    if scheme == "smooth_chain":
        scores, floor = jax.vmap(lambda ep: smooth.episode_scores_and_floor(
            ep, mean, cov, params, estimator, beta_switch, precision))(episodes)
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
        K = ex.colored_correlation(params.color_exponent, episodes.rewards.shape[-1]).astype(dtype)
        chol = jnp.linalg.cholesky(K)          # sigma per output scales z and so the scores by 1/sigma^2
        std = jnp.asarray(params.noise_std, dtype)
        scale = jnp.repeat(jnp.broadcast_to(std, (max(std.size, 1),)) ** -2, episodes.features.shape[-1])
        return per_episode(lambda ep: prefix_scores_from_cholesky(ep.features, ep.actions, mean, chol)) * scale
    rho = {"white": lambda p: 0.0, "coherent": lambda p: 1.0 - jnp.asarray(p.beta, dtype),
           "ou": ex.ou_correlation_per_step}
    if scheme in rho:
        r = jnp.asarray(rho[scheme](params), dtype)
        return per_episode(lambda ep: prefix_scores_ar1(ep.features, ep.actions, mean, params.noise_std, r))
    raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")


def uses_parameter_scores(scheme: str, params, estimator: str = "action", beta_switch: float = 1e-6) -> jax.Array:
    """() bool: whether :func:`scheme_scores` used a parameter-path form (chain below
    ``beta_switch`` or with the parameter estimator; piecewise with n >= 2 or the
    parameter estimator; smooth chain: :func:`gexplore.processes.smooth_chain.uses_parameter_scores`);
    never for action noise."""
    if scheme == "chain":
        return jnp.asarray((estimator == "parameter") | (jnp.asarray(params) < beta_switch))
    if scheme == "piecewise":
        return jnp.asarray((estimator == "parameter") | (jnp.asarray(params.n) >= 2))
    if scheme == "smooth_chain":
        return smooth.uses_parameter_scores(params, estimator, beta_switch)
    return jnp.asarray(False)


# ----------------------------------------------------------------------- estimator


def returns_to_go(rewards: jax.Array, baseline: jax.Array) -> jax.Array:
    """R_j = sum_{t>=j} (r_t - b_t); ``rewards`` (..., T), ``baseline`` (T,) -> (..., T)."""
    adv = rewards - baseline
    return jnp.flip(jnp.cumsum(jnp.flip(adv, -1), -1), -1)


def episode_scores(
    episode: Rollouts, mean: jax.Array, cov: jax.Array, beta: jax.Array, estimator: str, beta_switch: float,
    precision: jax.Array | None = None,
) -> jax.Array:
    """Prefix-score increments (T, d) of one episode under the chosen estimator
    (``precision``: optional Sigma_theta^{-1}, see :func:`prefix_scores_parameter`)."""
    return episode_scores_and_floor(episode, mean, cov, beta, estimator, beta_switch, precision)[0]


def episode_scores_and_floor(
    episode: Rollouts, mean: jax.Array, cov: jax.Array, beta: jax.Array, estimator: str, beta_switch: float,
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
    episodes: Rollouts, mean: jax.Array, cov: jax.Array, beta: jax.Array,
    estimator: str = "action", beta_switch: float = 1e-6, precision: jax.Array | None = None,
) -> jax.Array:
    """The generalized policy gradient (Sec. 2.1) from a batch of episodes.

    ``episodes`` holds arrays with a leading (E,) axis. Baseline b_t = mean over the E
    episodes of r_t. Returns (d,): mean over episodes of sum_j g_j R_j. ``precision``
    (d, d), if given, is Sigma_theta^{-1} (saves a solve per episode).
    """
    return gradient_and_floor(episodes, mean, cov, beta, estimator, beta_switch, precision)[0]


def gradient_and_floor(
    episodes: Rollouts, mean: jax.Array, cov: jax.Array, beta: jax.Array,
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
    return jnp.mean(jnp.sum(scores * R[..., None], axis=-2), axis=0)


def scheme_gradient(
    scheme: str, episodes: Rollouts, mean: jax.Array, cov: jax.Array, params,
    estimator: str = "action", beta_switch: float = 1e-6,
) -> jax.Array:
    """The policy gradient (d,) of Sec. 2.1 for any scheme (``gradient`` for the chain)."""
    return gradient_from_scores(scheme_scores(scheme, episodes, mean, cov, params, estimator, beta_switch),
                                episodes.rewards)
