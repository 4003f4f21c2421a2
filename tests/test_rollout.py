"""The one rollout and linear policies with several actions; the PG's scores and REPS's
ML objective for action_dim = 2 against autodiff of the exact joint log-likelihood."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State

from gexplore.processes import diagonal_chain as co
from gexplore import processes as ex
from gexplore import pg
from gexplore.core import policies
from gexplore.numerics import linalg
from gexplore import reps
from gexplore import registry
from gexplore.config import make_config
from gexplore.core.experiment import ITERATION, Experiment, run_trial
from gexplore.sweep import grid_program
from gexplore.core.rollout import rollout, sample_rollouts
from gexplore.processes import likelihood
from gexplore.processes import chain as chain_process
from gexplore.processes import action_noise


class TwoForce(Env):
    """A 2-D point mass pushed by two forces (obs [x, y, vx, vy], action (2,)), the
    action clipped to [-1, 1] and reported in info["action"]; done once |x| > 1."""

    def reset(self, rng):
        obs = jnp.concatenate([0.5 * jax.random.normal(rng, (2,)), jnp.zeros(2)])
        zero = jnp.zeros(())
        return State(pipeline_state=None, obs=obs, reward=zero, done=zero, info={"action": jnp.zeros(2)})

    def step(self, state, action):
        a = jnp.clip(action, -1.0, 1.0)
        v = 0.9 * state.obs[2:] + 0.1 * a
        x = state.obs[:2] + 0.1 * v
        obs = jnp.concatenate([x, v])
        done = jnp.maximum(state.done, (jnp.abs(x[0]) > 1.0).astype(jnp.float32))
        return state.replace(obs=obs, reward=-jnp.sum(x**2), done=done, info={"action": a})

    @property
    def observation_size(self):
        return 4

    @property
    def action_size(self):
        return 2

    @property
    def backend(self):
        return "analytic"


ENV = TwoForce()
POLICY = policies.identity(4, 2)
P = POLICY.num_params


def test_vec_ordering_puts_output_k_in_block_k():
    theta = jnp.arange(8.0)
    cols = policies.unvec(theta, 2)
    np.testing.assert_array_equal(cols, [[0, 1, 2, 3], [4, 5, 6, 7]])   # Theta[:, k] = theta[4k:4k+4]
    np.testing.assert_array_equal(policies.vec(cols), theta)
    phi = jnp.array([1.0, 0.0, 2.0, -1.0])
    np.testing.assert_allclose(POLICY.act(theta, phi), [0 + 4 - 3, 4 + 12 - 7])


def test_rollout_actions_are_the_policy_of_the_recorded_parameters_and_the_env_applies_its_clip():
    ro = jax.jit(lambda k: rollout(ENV, k, POLICY, 0.3, jnp.zeros(P), 2.0 * jnp.eye(P), 12))(jax.random.PRNGKey(0))
    assert ro.actions.shape == ro.applied.shape == (12, 2) and ro.thetas.shape == (12, P)
    want = jnp.einsum("tkf,tf->tk", policies.unvec(ro.thetas, 2), ro.features)
    np.testing.assert_allclose(ro.actions, want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ro.applied, jnp.clip(ro.actions, -1, 1))
    np.testing.assert_array_equal(ro.next_obs[:-1], ro.obs[1:])


def test_mask_is_one_up_to_and_including_the_terminating_step():
    ro = jax.jit(lambda k: sample_rollouts(ENV, k, 200, POLICY, 0.0, jnp.zeros(P), 30.0 * jnp.ones(P), 40))(
        jax.random.PRNGKey(1))
    m = np.asarray(ro.mask)
    assert np.all(np.diff(m, axis=1) <= 0) and np.all(m[:, 0] == 1)
    ended = np.abs(np.asarray(ro.next_obs)[..., 0]) > 1.0              # step t ended the episode
    some = ended.any(axis=1)
    assert 0 < some.sum() < len(some)
    np.testing.assert_array_equal(m.sum(axis=1), np.where(some, np.argmax(ended, axis=1) + 1, 40))


def test_the_parameters_of_every_step_have_the_chains_marginal():
    mean = jnp.linspace(-1.0, 1.0, P)
    sd = jnp.linspace(0.5, 2.0, P)
    ro = jax.jit(lambda k: sample_rollouts(ENV, k, 4000, POLICY, 0.2, mean, sd, 6))(jax.random.PRNGKey(2))
    th = np.asarray(ro.thetas)                                            # (N, T, P)
    n = th.shape[0]
    np.testing.assert_allclose(th.mean(0), np.broadcast_to(mean, (6, P)), atol=5 * float(sd.max()) / np.sqrt(n))
    np.testing.assert_allclose(th.std(0) / sd, 1.0, atol=5 * np.sqrt(0.5 / n))


def test_action_noise_for_two_actions_needs_a_noise_std_per_action():
    with pytest.raises(ValueError, match="noise_std broadcast to"):
        rollout(ENV, jax.random.PRNGKey(0), POLICY, ex.WhiteNoiseParams(jnp.float32(1.0)), jnp.zeros(P),
                jnp.eye(P), 5, ex.white_noise)
    ro = rollout(ENV, jax.random.PRNGKey(0), POLICY, ex.WhiteNoiseParams(jnp.ones(2)), jnp.zeros(P),
                 jnp.eye(P), 5, ex.white_noise)
    noise = ro.actions                                                     # mean 0: the actions are the noise
    assert not np.allclose(noise[:, 0], noise[:, 1])


# ----------------------------------------------- PG scores, action_dim = 2

T = 7
BLOCKS = (np.array([[1.5, 0.3, 0.0, 0.1], [0.3, 0.6, 0.1, 0.0], [0.0, 0.1, 0.8, 0.2], [0.1, 0.0, 0.2, 1.1]]),
          np.diag([0.4, 0.9, 1.3, 0.7]))
COV = jnp.asarray(np.block([[BLOCKS[0], np.zeros((4, 4))], [np.zeros((4, 4)), BLOCKS[1]]]), jnp.float32)
MEAN = jnp.array([0.2, -0.5, 0.1, 0.3, -0.2, 0.4, 0.0, -0.1])


def episode(beta, scheme=ex.beta_chain, params=None, seed=3):
    params = jnp.float32(beta) if params is None else params
    return rollout(ENV, jax.random.PRNGKey(seed), POLICY, params, MEAN, jnp.linalg.cholesky(COV), T, scheme)


def joint_logdensity(mu, features, actions, t, beta):
    """log p(a_0..a_t) of the stacked actions, a_j = S_j vec(Theta_j), S_j = I_2 (x) phi_j^T,
    vec(Theta) on the chain: Cov(a_j, a_k) = S_j Sigma S_k^T (1-beta)^|j-k| (dense, joint)."""
    S = jnp.einsum("ab,tf->tabf", jnp.eye(2), features).reshape(T, 2, P)[: t + 1]
    lag = jnp.abs(jnp.arange(t + 1)[:, None] - jnp.arange(t + 1)[None, :])
    corr = jnp.where(lag == 0, 1.0, (1.0 - beta) ** lag)
    cov = jnp.einsum("jap,pq,kbq,jk->jakb", S, COV, S, corr).reshape(2 * (t + 1), 2 * (t + 1))
    return jax.scipy.stats.multivariate_normal.logpdf(actions[: t + 1].reshape(-1), (S @ mu).reshape(-1), cov)


_joint_prefix_score = jax.jit(jax.grad(joint_logdensity), static_argnums=3)   # one program per t, for every beta


@pytest.mark.parametrize("form", ["cholesky", "kalman"])
@pytest.mark.parametrize("beta", [0.3, 1.0])
def test_two_action_prefix_scores_equal_autodiff_of_the_joint_prefix_log_density(form, beta):
    ep = episode(beta)
    fn = chain_process.prefix_scores_cholesky if form == "cholesky" else chain_process.prefix_scores_kalman
    g = fn(ep.features, ep.actions, MEAN, COV, beta)
    assert g.shape == (T, P)
    for t in (0, 3, T - 1):
        auto = _joint_prefix_score(MEAN, ep.features, ep.actions, t, jnp.float32(beta))
        np.testing.assert_allclose(g[: t + 1].sum(0), auto, rtol=3e-3, atol=3e-3 * float(jnp.abs(auto).max()))


def test_two_action_kalman_log_density_is_the_joint_one():
    ep = episode(0.4)
    _, logp = chain_process.kalman_filter(ep.features, ep.actions, MEAN, COV, 0.4)
    np.testing.assert_allclose(logp.sum(), joint_logdensity(MEAN, ep.features, ep.actions, T - 1, 0.4), rtol=1e-3)


def test_two_action_gpomdp_is_the_beta_one_form():
    ep = episode(1.0)
    np.testing.assert_allclose(likelihood.gpomdp_scores(ep.features, ep.actions, MEAN, COV),
                               chain_process.prefix_scores_kalman(ep.features, ep.actions, MEAN, COV, 1.0), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("beta", [0.0, 0.3])
def test_two_action_parameter_path_scores_equal_autodiff_of_the_path_log_density(beta):
    ep = episode(beta)

    def logp(mu):
        first = jax.scipy.stats.multivariate_normal.logpdf(ep.thetas[0], mu, COV)
        if beta == 0.0:
            return first
        innov = ep.thetas[1:] - (1 - beta) * ep.thetas[:-1] - beta * mu
        return first + jnp.sum(jax.scipy.stats.multivariate_normal.logpdf(innov, jnp.zeros(P), (2 * beta - beta**2) * COV))

    scores = chain_process.prefix_scores_parameter(ep.thetas, MEAN, COV, beta)
    np.testing.assert_allclose(scores.sum(0), jax.grad(logp)(MEAN), rtol=2e-3, atol=2e-3)


def test_two_action_ar1_noise_scores_equal_autodiff_of_the_noise_log_density():
    rho, sigma = 0.6, jnp.array([1.5, 0.7])
    params = ex.CoherentNoiseParams(sigma, jnp.float32(1 - rho))
    ep = episode(None, ex.coherent_noise, params)
    lag = jnp.abs(jnp.arange(T)[:, None] - jnp.arange(T)[None, :])

    def logp(mu):
        mean = jnp.einsum("tf,kf->tk", ep.features, mu.reshape(2, 4))
        return sum(jax.scipy.stats.multivariate_normal.logpdf(ep.actions[:, k], mean[:, k], sigma[k] ** 2 * rho**lag)
                   for k in range(2))

    g = action_noise.prefix_scores_ar1(ep.features, ep.actions, MEAN, sigma, rho)
    np.testing.assert_allclose(g.sum(0), jax.grad(logp)(MEAN), rtol=2e-3, atol=2e-3)


@pytest.mark.parametrize("per_parameter", [False, True])
def test_two_action_learned_beta_scores_equal_autodiff(per_parameter):
    beta = jnp.linspace(0.2, 0.6, P) if per_parameter else jnp.float32(0.4)
    scheme = co.diagonal_chain if per_parameter else ex.beta_chain
    ep = episode(None, scheme, beta)
    L = jnp.linalg.cholesky(COV)

    def logp(mu, b):
        blocks = linalg.output_blocks(L, 2)
        bs = b.reshape(2, 4) if per_parameter else (b, b)
        return sum(jax.scipy.stats.multivariate_normal.logpdf(
            ep.actions[:, k], ep.features @ mu.reshape(2, 4)[k], co.action_covariance(ep.features, blocks[k], bs[k]))
            for k in range(2))

    g, h, _, _ = co.kalman_scores(ep.features, ep.actions, MEAN, L, beta)
    gm, gb = jax.grad(logp, argnums=(0, 1))(MEAN, beta)
    np.testing.assert_allclose(g.sum(0), gm, rtol=3e-3, atol=3e-3)
    np.testing.assert_allclose(h.sum(0).reshape(jnp.shape(gb)) if per_parameter else h.sum(), gb, rtol=3e-3, atol=3e-3)


def test_pg_iterates_on_a_users_two_action_env():
    cfg = make_config(learner="pg", trials=1, iterations=3, episodes=4, horizon=10, beta=[0.5], alpha=[0.01],
                      figures=["fig1a"])
    exp = pg.make_experiment(cfg, env=ENV)
    hyper = {"beta": 0.5, "alpha": 0.01}
    state, metrics = jax.jit(lambda k: exp.iteration(exp.init(k, hyper), hyper))(jax.random.PRNGKey(0))
    assert state.mean.shape == (P,)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in metrics.values())
    assert np.all(np.isfinite(np.asarray(run_trial(exp, jax.random.PRNGKey(1), hyper)["reward"])))


@functools.cache
def _point_mass_rewards():
    """(trials, iterations) rewards of the Fig. 1a learner on the point mass at beta = 0.5
    as one jitted function of the step size (compiled once for every alpha)."""
    exp = registry.make_experiment(make_config(trials=1, beta=[0.5], alpha=[0.1], figures=[]))
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    return jax.jit(lambda a: jax.vmap(lambda k: run_trial(exp, k, {"beta": 0.5, "alpha": a})["reward"])(keys))


def _pg_learning_gain(alpha: float) -> float:
    """Mean over 4 trials of (mean reward of the last 3 iterations - of the first 3) of
    the Fig. 1a learner on the point mass at beta = 0.5 and step size ``alpha``."""
    r = np.asarray(_point_mass_rewards()(jnp.float32(alpha)))
    return float(np.mean(r[:, -3:]) - np.mean(r[:, :3]))


LEARNING_MARGIN = 0.3   # reward per step; the learner gains about 0.64 at alpha = 0.1


def test_pg_learns_on_the_point_mass():
    assert _pg_learning_gain(0.1) > LEARNING_MARGIN


def test_the_learning_margin_is_missed_by_a_zeroed_or_sign_flipped_gradient():
    # a negative step size ascends -J (the sign-flipped gradient), zero keeps the initial policy
    assert _pg_learning_gain(0.0) < LEARNING_MARGIN
    assert _pg_learning_gain(-0.1) < LEARNING_MARGIN


# ----------------------------------------------- REPS ML, action_dim = 2


def ml_batch(M=3, H=5, seed=4):
    ro = sample_rollouts(ENV, jax.random.PRNGKey(seed), M, POLICY, 0.4, MEAN, jnp.sqrt(jnp.diag(COV)), H)
    w = jax.random.uniform(jax.random.PRNGKey(seed + 1), ro.mask.shape, minval=0.2, maxval=2.0)
    return ro.features, ro.actions, w, ro.mask


def joint_ml_objective(mean, log_d, features, actions, weights, mask, beta, sigma):
    """The paper's objective over both outputs at once: 1/(2N) sum_i [log det C_i +
    u_i^T C_i^{-1} u_i], C_i the (2H, 2H) covariance of rollout i's stacked actions
    (vec(Theta) on the chain, diagonal D) plus sigma^2 I, u = W^{1/2} (a - F mu)."""
    M, H, F = features.shape
    d = jnp.exp(log_d)
    S = jnp.einsum("ab,mhf->mhabf", jnp.eye(2), features).reshape(M, H, 2, P)
    lag = jnp.abs(jnp.arange(H)[:, None] - jnp.arange(H)[None, :])
    corr = (1.0 - beta) ** lag
    total, count = 0.0, 0.0
    for i in range(M):
        v = np.asarray(mask[i]) > 0
        Si = S[i][v]
        c = jnp.einsum("jap,p,kbp,jk->jakb", Si, d, Si, corr[np.ix_(v, v)]).reshape(2 * v.sum(), -1)
        c = c + sigma**2 * jnp.eye(c.shape[0])
        u = (jnp.sqrt(weights[i][v])[:, None] * (actions[i][v] - Si @ mean)).reshape(-1)
        total = total + jnp.linalg.slogdet(c)[1] + u @ jnp.linalg.solve(c, u)
        count = count + v.sum()
    return 0.5 * total / count


def per_output_objective(mean, log_d, features, actions, weights, mask, beta, sigma):
    """The objective REPS minimises for two outputs: the sum of mlfit.ml_objective per output."""
    mu, d = mean.reshape(2, -1), jnp.exp(log_d).reshape(2, -1)
    return sum(reps.ml_objective(d[k], sigma, features, actions[..., k], weights, mask, mu[k], beta) for k in range(2))


def test_two_action_ml_objective_and_its_gradient_equal_autodiff_of_the_joint_likelihood():
    features, actions, w, mask = ml_batch()
    log_d = jnp.log(jnp.linspace(0.3, 2.0, P))
    mask = np.asarray(mask)
    grads = lambda fn: jax.jit(jax.value_and_grad(lambda mu, ld: fn(mu, ld, features, actions, w, mask, 0.4, 0.3),
                                                  argnums=(0, 1)))(MEAN, log_d)
    ours, (g_mu, g_d) = grads(per_output_objective)
    want, (w_mu, w_d) = grads(joint_ml_objective)
    np.testing.assert_allclose(ours, want, rtol=1e-4)
    np.testing.assert_allclose(g_mu, w_mu, rtol=2e-3, atol=2e-3 * float(jnp.abs(w_mu).max()))
    np.testing.assert_allclose(g_d, w_d, rtol=2e-3, atol=2e-3 * float(jnp.abs(w_d).max()))


@pytest.mark.slow
def test_two_action_ml_fit_maximises_the_joint_likelihood_in_the_mean():
    features, actions, w, mask = ml_batch()
    settings = reps.MLSettings(d_form="diag", sigma=0.3)
    d0 = jnp.diag(COV)
    fit = jax.jit(lambda: reps.weighted_ml_outputs(features, actions, w, mask, 0.4, MEAN, d0, settings))()
    assert float(fit.ok) == 1.0 and fit.mean.shape == fit.d.shape == (P,)
    mask = np.asarray(mask)
    obj = jax.jit(jax.value_and_grad(lambda mu, log_d: joint_ml_objective(mu, log_d, features, actions, w, mask,
                                                                          0.4, 0.3)))
    value, g_mu = obj(fit.mean, jnp.log(fit.d))                          # mu is the GLS optimum given D
    np.testing.assert_allclose(fit.objective, value, rtol=1e-4, atol=1e-4)
    scale = float(jnp.abs(obj(MEAN, jnp.log(fit.d))[1]).max())
    assert float(jnp.abs(g_mu).max()) < 1e-3 * scale


def test_reps_iterates_on_a_users_two_action_env():
    cfg = reps.REPSConfig(initial_rollouts=6, new_rollouts=3, horizon=8, num_features=10, reset_samples=20,
                          d_init=(1.0,))
    exp = reps.make_experiment(cfg, env=ENV, num_iterations=2)
    hyper = {"beta": 0.5}
    state, metrics = jax.jit(lambda k: exp.iteration(exp.init(k, hyper), hyper))(jax.random.PRNGKey(0))
    assert state.mean.shape == state.d.shape == metrics["policy_mean"].shape == (P,)
    assert state.replay.actions.shape == (6, 8, 2)
    assert np.isfinite(float(metrics["reward"])) and float(metrics["ml_ok"]) == 1.0


def test_reps_d_init_is_one_entry_one_per_feature_or_one_per_parameter_of_the_envs_policy():
    d = lambda d_init: reps.initial_d(reps.REPSConfig(d_init=d_init), POLICY, jnp.float32)
    np.testing.assert_array_equal(d((2.0,)), np.full(P, 2.0))
    np.testing.assert_array_equal(d((1.0, 2.0, 3.0, 4.0)), [1, 2, 3, 4, 1, 2, 3, 4])
    np.testing.assert_array_equal(d(tuple(range(1, P + 1))), np.arange(1, P + 1))
    with pytest.raises(ValueError, match=r"reps.d_init must have 1 or 4 or 8 entries"):
        d((1.0, 2.0))


def test_a_path_given_to_the_rollout_and_an_observer_in_its_loop_change_nothing_else():
    key, beta, L = jax.random.PRNGKey(5), 0.3, 0.5 * jnp.eye(P)
    plain = rollout(ENV, key, POLICY, beta, MEAN, L, 12)
    path = ex.sample_scheme(jax.random.split(key)[1], ex.beta_chain, beta, MEAN, None, 12, scale_tril=L)
    count = _ro_observer()
    given, seen, out = rollout(ENV, key, POLICY, beta, MEAN, L, 12, path=path, observer=count)
    for name in ("obs", "actions", "applied", "rewards", "mask", "thetas"):
        np.testing.assert_array_equal(getattr(given, name), getattr(plain, name), err_msg=name)
    np.testing.assert_allclose(out, jnp.cumsum(plain.rewards))          # the observer saw every step's record
    np.testing.assert_allclose(seen, jnp.sum(plain.rewards))


def _ro_observer():
    from gexplore.core.rollout import Observer

    def step(total, row):
        total = total + row.rewards
        return total, total

    return Observer(jnp.zeros(()), step)


def test_the_fused_chain_iteration_on_two_actions_and_ending_episodes_gives_the_gradient_of_its_episodes():
    from test_pg import assert_fused_iteration_matches_its_episodes

    alone = assert_fused_iteration_matches_its_episodes(ENV, POLICY, jax.random.PRNGKey(2), jnp.float32(0.4), MEAN,
                                                        9.0 * COV, 40, 16)
    assert 0 < float(alone.mask.mean()) < 1                              # some episodes end


def _counting_experiment(warmup: int) -> Experiment:
    """A carry that counts iterations; metrics: the index the iteration was given."""
    def iteration(carry, hyper):
        index = hyper.get(ITERATION, carry)
        return carry + 1, {"reward": jnp.asarray(index, jnp.float32), "seen": jnp.asarray(carry, jnp.float32)}
    return Experiment(axes=("beta",), init=lambda key, hyper: jnp.int32(0), iteration=iteration,
                      num_iterations=3, warmup=warmup)


@pytest.mark.parametrize("warmup", [0, 2])
def test_warm_up_iterations_run_first_and_only_the_others_are_recorded(warmup):
    exp = _counting_experiment(warmup)
    one = run_trial(exp, jax.random.PRNGKey(0), {"beta": 0.5})
    grid = jax.jit(grid_program(exp, progress=False))(jax.random.split(jax.random.PRNGKey(0), 2),
                                                      {"beta": jnp.array([0.5, 1.0])})
    want = np.arange(warmup, warmup + 3, dtype=np.float32)
    np.testing.assert_array_equal(one["seen"], want)
    np.testing.assert_array_equal(grid["seen"], np.stack([want, want], axis=1))
    np.testing.assert_array_equal(one["reward"], want)             # the index counts the warm-up
