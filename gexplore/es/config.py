"""The settings of the evolution-strategies learner (``[es]``, :mod:`gexplore.es`)."""

from __future__ import annotations

import dataclasses

from gexplore.fields import check_fields, field, read_when_true

ACTIVATIONS = ("tanh", "relu", "swish")
OUTPUTS = ("tanh", "linear")
SHAPINGS = ("centered_rank", "none")
CREDITS = ("causal", "episode")
OPTIMIZERS = ("adam", "sgd")


@dataclasses.dataclass(frozen=True)
class ESConfig:
    """Settings of parameter-space ES over all the weights of an MLP policy.

    hidden_sizes: widths of the MLP's hidden layers (flax ``Dense`` layers).
    activation: nonlinearity of the hidden layers.
    output: ``"tanh"`` squashes each action into [-1, 1] (brax's action range);
      ``"linear"`` leaves it to the env (MuJoCo clips to ``ctrlrange``).
    noise_std: sigma of Sigma_theta = sigma^2 I over the P weights; a list is a grid axis.
    antithetic: episodes come in pairs whose whole noise paths are mirrored,
      theta^-_t = 2 mu - theta^+_t (both with the same env reset); ``episodes`` must be even.
    shaping: ``"centered_rank"``: returns are replaced by their centred ranks in
      [-0.5, 0.5] over the iteration's episodes (ties share their mean rank);
      ``"none"``: returns minus their mean over the episodes.
    credit: ``"causal"``: the score increment of step t weighs the shaped return to go
      from t (the policy gradient's causality, :mod:`gexplore.es.gradient`);
      ``"episode"``: every increment weighs the shaped episode return (the score of the
      whole path). The two agree at beta = 0, where only theta_0 carries a score.
    optimizer: the optax rule that applies the gradient, with the grid's ``alpha`` as
      its learning rate.
    obs_norm: observations are standardised by a running mean and variance of every
      observation seen in earlier iterations (Augmented Random Search, V2); the first
      iteration uses mean 0, std 1.
    obs_std_floor: a running standard deviation below this is taken as this (counted:
      ``health_obs_std_floor``, the fraction of observation entries floored).
    eval_episodes: episodes per iteration of the mean policy theta_t = mu, without
      exploration noise (the return ES reports; metrics ``eval_reward``, ``eval_return``);
      0: none. They count in the run's env steps and never in the gradient.
    """

    hidden_sizes: tuple[int, ...] = field((32, 32), low=1, length=(0, None), integer=True,
                                          doc="widths of the MLP's hidden layers (empty: a linear policy)")
    activation: str = field("tanh", choices=ACTIVATIONS, doc="nonlinearity of the hidden layers")
    output: str = field("tanh", choices=OUTPUTS,
                        doc="tanh squashes each action into [-1, 1]; linear leaves limits to the env")
    noise_std: float | tuple[float, ...] = field(0.05, low=0.0, low_open=True, length=(1, None), traced="axis",
                                                 doc="sigma of Sigma_theta = sigma^2 I over all weights; "
                                                     "a list is a grid axis")
    antithetic: bool = field(True, doc="mirrored pairs of whole noise paths (episodes must be even)")
    shaping: str = field("centered_rank", choices=SHAPINGS,
                         doc="returns replaced by centred ranks, or minus their mean ('none')")
    credit: str = field("causal", choices=CREDITS,
                        doc="step t's score weighs the shaped return to go from t, or the episode's")
    optimizer: str = field("adam", choices=OPTIMIZERS, doc="optax rule applying the gradient; alpha its rate")
    obs_norm: bool = field(True, doc="standardise observations by running mean and variance (as ARS V2)")
    obs_std_floor: float = field(1e-3, low=0.0, low_open=True, read_when=read_when_true("obs_norm"),
                                 doc="running std below this is taken as this (counted: health_obs_std_floor)")
    eval_episodes: int = field(0, low=0, doc="episodes per iteration of the noise-free mean policy "
                                             "(metrics eval_reward, eval_return); 0: none")

    def validate(self, prefix: str = "es") -> None:
        check_fields(self, prefix)
