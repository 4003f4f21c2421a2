"""The settings of the PPO learner (``[ppo]``): networks, exploration, loss and optimiser.

The learning rate is the config's ``alpha`` (a grid axis, as the PG's step size) and the
coherence of the chain its ``beta`` (a grid axis); ``episodes`` are the parallel envs of
one iteration, each running one episode of ``horizon`` steps from a reset.
"""

from __future__ import annotations

import dataclasses

from gexplore.fields import ReadWhen, check_fields, field, read_when_equal

__all__ = ["EXPLORATIONS", "LIKELIHOODS", "ACTIVATIONS", "PARAMETER_SPACE", "ADVANTAGES", "TIME_LIMITS",
           "ADVANTAGE_TIMINGS", "OBS_STATS_UPDATES", "PPOConfig"]

EXPLORATIONS = ("white", "chain", "piecewise", "colored")
LIKELIHOODS = ("exact", "marginal")
ACTIVATIONS = ("tanh", "relu", "swish")
ADVANTAGES = ("gae", "vtrace")
TIME_LIMITS = ("bootstrap", "drop")
ADVANTAGE_TIMINGS = ("iteration", "minibatch")
OBS_STATS_UPDATES = ("after", "before")
# the schemes whose noise is a_t = z(s_t)^T theta_t on the last hidden layer (gSDE's form)
PARAMETER_SPACE = ("chain", "piecewise")

_CORRELATED = ReadWhen(lambda s, c: s.exploration != "white", '{prefix}.exploration is not "white"')
_PARAMETER = ReadWhen(lambda s, c: s.exploration in PARAMETER_SPACE,
                      '{prefix}.exploration is "chain" or "piecewise"')


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Settings of the PPO learner (:mod:`gexplore.ppo.learner`).

    exploration: the noise of the policy a_t = mu_w(s_t) + noise_t
      (:mod:`gexplore.ppo.exploration`): ``"white"`` n_t ~ N(0, diag sigma^2) i.i.d.
      with a learned state-independent log sigma (A,); ``"chain"`` z(s_t)^T theta_t,
      z the last hidden layer of the actor (gradient stopped), theta_t (F, A) the
      chain of Eq. 5 around 0 with coherence ``beta`` and a learned diagonal Sigma
      (beta = 1: gSDE resampled every step); ``"piecewise"`` the same z(s_t)^T theta_t
      with theta redrawn every ``block_length`` steps (gSDE's ``sde_sample_freq``);
      ``"colored"`` 1/f^c action noise, c = ``color_exponent`` (pink noise at 1), with
      a learned log sigma (A,).
    likelihood: the density of the PPO ratio: ``"exact"`` log p(a_t | a_<t, s_<=t),
      the conditional density of each action given the episode so far (the Kalman
      filter of actions of :mod:`gexplore.numerics.kalman` with z(s_t) as the
      observation row; colored noise's whitener); ``"marginal"`` log p(a_t | s_t), the
      per-step marginal (what gSDE uses). White noise has one density.
    block_length: steps each draw of theta is held with ``"piecewise"``.
    color_exponent: exponent c of the colored noise's power spectral density ~ 1/f^c.
    base_std: with ``"chain"`` / ``"piecewise"``, the std of an independent white action
      noise added to z^T theta (0: none, the actions are z^T theta alone, as in gSDE;
      the exact density of an action is then degenerate where an episode's earlier
      actions fix it: at beta = 0 after F steps, within a piecewise block where z(s_t)
      changes slowly; the exact ratio of those needs base_std > 0: docs/BEYOND.md, section 9).
    hidden_sizes: widths of the hidden layers of the actor and of the critic (two MLPs).
    activation: their activation.
    init_std: the initial standard deviation of the action noise: sigma = init_std for
      white and colored noise; Sigma = (init_std^2 / F) I for the parameter-space
      schemes, so an action's std is init_std |z| / sqrt(F) <= init_std.
    discount, gae_lambda: gamma and lambda of GAE (Schulman et al. 2016).
    advantage: the policy's advantage: ``"gae"`` A_t of GAE; ``"vtrace"`` r_t + gamma
      (1 - d_t) R_{t+1} - V(s_t), R the GAE targets (IMPALA's policy-gradient
      advantage, on-policy; what brax's PPO uses). The value targets are R_t in both.
    time_limit: the last step of an episode that reaches the horizon without an end:
      ``"bootstrap"`` its TD error bootstraps V(s_T); ``"drop"`` its TD error and
      advantage are 0 and its target its own value (brax's PPO, whose
      ``bootstrap_on_timeout`` is off by default). Formulas: :mod:`gexplore.ppo.loss`.
    advantage_timing: when advantages and targets are computed: ``"iteration"`` once,
      from the critic before the iteration's update; ``"minibatch"`` at every minibatch
      step from the current critic (brax's PPO).
    obs_stats_update: when the running observation statistics absorb an iteration's
      observations: ``"after"`` its update (the update sees the statistics its episodes
      were run with, so the first ratio is exactly 1); ``"before"`` it (brax's PPO: the
      behaviour densities keep the statistics of the rollout).
    clip: epsilon of the clipped objective (Schulman et al. 2017, Eq. 7).
    epochs, minibatches: passes over an iteration's episodes, and minibatches of
      episodes per pass (``episodes`` must be a multiple of it; whole episodes, so the
      exact density sees each episode from its start).
    value_coef, entropy_coef: weights of the value loss and of the entropy bonus (the
      per-step marginal entropy).
    max_grad_norm: the global norm the gradient of a minibatch is clipped to (inf: no
      clip); metric ``health_grad_clipped`` is the fraction of updates where it acted.
    reward_scale: rewards are multiplied by this in the losses (not in the metrics).
    normalize_advantages, advantage_eps: standardise the advantages of each minibatch,
      (A - mean) / (std + advantage_eps).
    normalize_observations: feed the networks (s - m) / sqrt(v + obs_var_eps), m and v
      the running mean and variance of every observation seen in earlier iterations.
    obs_var_eps: the constant added to the running variance (always acts).
    eval_episodes: episodes per iteration of the mean policy a_t = mu_w(s_t), without
      exploration noise, run with the networks and statistics the iteration's exploring
      episodes used (before its update; metrics ``eval_reward``, ``eval_return``); 0:
      none. They count in the run's env steps and never enter the loss.
    """

    exploration: str = field("chain", choices=EXPLORATIONS,
                             doc="action noise: white (learned log std), chain (z(s)^T theta_t, Eq. 5 with beta), "
                                 "piecewise (gSDE sde_sample_freq) or colored (1/f^c)")
    likelihood: str = field("exact", choices=LIKELIHOODS, read_when=_CORRELATED,
                            doc="density of the PPO ratio: exact (each action given the episode so far, Kalman "
                                "filter) or marginal (per step, as gSDE)")
    block_length: int = field(4, low=1, unit="steps", read_when=read_when_equal("exploration", "piecewise"),
                              doc="steps each draw of theta is held (gSDE's sde_sample_freq)")
    color_exponent: float = field(1.0, low=0.0, high=2.0, read_when=read_when_equal("exploration", "colored"),
                                  doc="exponent c of the colored noise's spectrum 1/f^c (1: pink)")
    base_std: float = field(0.0, low=0.0, read_when=_PARAMETER,
                            doc="std of a white action noise added to z^T theta (0: none, as gSDE)")
    hidden_sizes: tuple[int, ...] = field((64, 64), low=1, length=(1, None),
                                          doc="hidden layer widths of the actor and of the critic")
    activation: str = field("tanh", choices=ACTIVATIONS, doc="activation of the hidden layers")
    init_std: float = field(1.0, low=0.0, low_open=True,
                            doc="initial action-noise std (parameter space: Sigma = init_std^2 / F I)")
    discount: float = field(0.99, low=0.0, high=1.0, doc="gamma of GAE")
    gae_lambda: float = field(0.95, low=0.0, high=1.0, doc="lambda of GAE")
    advantage: str = field("gae", choices=ADVANTAGES,
                           doc="policy advantage: gae, or vtrace (r_t + gamma R_{t+1} - V(s_t), brax's PPO)")
    time_limit: str = field("bootstrap", choices=TIME_LIMITS,
                            doc="last step at the horizon: bootstrap V(s_T), or drop (TD error and advantage 0, "
                                "brax's PPO)")
    advantage_timing: str = field("iteration", choices=ADVANTAGE_TIMINGS,
                                  doc="advantages and targets from the critic before the update (iteration) or "
                                      "the current critic at each minibatch (minibatch, brax's PPO)")
    obs_stats_update: str = field("after", choices=OBS_STATS_UPDATES, read_when=ReadWhen(
        lambda s, c: s.normalize_observations, "{prefix}.normalize_observations = true"),
        doc="observation statistics absorb an iteration's observations after its update, or before it "
            "(brax's PPO)")
    clip: float = field(0.2, low=0.0, low_open=True, doc="epsilon of the clipped objective")
    epochs: int = field(4, low=1, doc="passes over an iteration's episodes")
    minibatches: int = field(4, low=1, doc="minibatches of whole episodes per pass (divides episodes)")
    value_coef: float = field(0.5, low=0.0, doc="weight of the value loss")
    entropy_coef: float = field(0.0, low=0.0, doc="weight of the entropy bonus (per-step marginal entropy)")
    max_grad_norm: float = field(0.5, low=0.0, low_open=True, finite=False,
                                 doc="global norm a minibatch gradient is clipped to (inf: none; counted: "
                                     "health_grad_clipped)")
    reward_scale: float = field(1.0, low=0.0, low_open=True, doc="rewards are multiplied by this in the losses")
    normalize_advantages: bool = field(True, doc="standardise the advantages of each minibatch: (A - mean) / "
                                                 "(std + advantage_eps)")
    advantage_eps: float = field(1e-8, low=0.0, low_open=True, read_when=ReadWhen(
        lambda s, c: s.normalize_advantages, "{prefix}.normalize_advantages = true"),
        doc="added to the advantages' std where they are standardised (always acts)")
    normalize_observations: bool = field(True, doc="running mean/variance normalisation of the observations")
    obs_var_eps: float = field(1e-8, low=0.0, low_open=True, read_when=ReadWhen(
        lambda s, c: s.normalize_observations, "{prefix}.normalize_observations = true"),
        doc="added to the running variance of the observations")
    eval_episodes: int = field(0, low=0, doc="episodes per iteration of the noise-free mean policy mu_w(s) "
                                             "(metrics eval_reward, eval_return); 0: none")

    def validate(self, prefix: str = "ppo") -> None:
        check_fields(self, prefix)
        if not all(isinstance(h, int) and not isinstance(h, bool) for h in self.hidden_sizes):
            raise ValueError(f"{prefix}.hidden_sizes must be integers >= 1, got {list(self.hidden_sizes)}")
