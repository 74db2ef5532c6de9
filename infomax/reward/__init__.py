"""Learned rewards r_hat(o, a) from pairwise preferences (the seed's section 4).

- ``preference``: the Bradley-Terry likelihood of labels given segment returns, labels
  ``LEFT``/``RIGHT``/``TIE`` and the cross-entropy loss.
- ``bnn``: the mean-field Gaussian Bayesian network (``MeanField``), sampling, closed-form KLs and
  the negative ELBO.
- ``mlp`` / ``ensemble``: the deterministic and bootstrap-ensemble baselines.
- ``laplace``: a Bayesian last layer (``LastLayer``): MAP features, a full-covariance Laplace
  posterior over the output weights, whose spread is data-localised.
- ``buffer``: the fixed-capacity label buffer (``LabelBuffer``) and minibatch sampling.
- ``model``: ``make_reward_model(cfg, input_size) -> RewardModel``, one interface over the four.
- ``policy_reward``: the normalised reward handed to the policy optimiser.
"""

from infomax.reward.bnn import (MeanField, elbo_loss, gaussian_kl, init_mean_field, kl_between,
                                kl_to_prior, mean_reward, posterior_std, sample_params)
from infomax.reward.bnn import predict as bnn_predict
from infomax.reward.buffer import (LabelBuffer, PairBatch, add, init_buffer, num_labels,
                                   sample_batch)
from infomax.reward.ensemble import bootstrap_weights, init_ensemble, predict_members
from infomax.reward.laplace import LastLayer, map_loss, posterior_scale
from infomax.reward.mlp import mle_loss
from infomax.reward.model import RewardModel, make_reward_model
from infomax.reward.networks import (Dense, Params, apply_mlp, hidden_features, init_mlp,
                                     reward_inputs)
from infomax.reward.policy_reward import (PolicyReward, RewardNormalizer, init_normalizer,
                                          lower_confidence_bound, make_policy_reward, normalize,
                                          update_normalizer)
from infomax.reward.preference import (ANSWER_CANT_TELL, ANSWER_LEFT, ANSWER_RIGHT, ANSWER_TIE,
                                       LEFT, RIGHT, TIE, answer_to_label,
                                       preference_log_likelihood, preference_log_probs,
                                       preference_loss, preference_probability, segment_return)
from infomax.reward.train import RewardState

__all__ = [
    "ANSWER_CANT_TELL", "ANSWER_LEFT", "ANSWER_RIGHT", "ANSWER_TIE", "Dense", "LEFT",
    "LabelBuffer", "LastLayer", "MeanField", "PairBatch", "Params", "PolicyReward", "RIGHT",
    "RewardModel", "RewardNormalizer", "RewardState", "TIE", "add", "answer_to_label", "apply_mlp",
    "bnn_predict", "bootstrap_weights", "elbo_loss", "gaussian_kl", "hidden_features",
    "init_buffer", "init_ensemble", "init_mean_field", "init_mlp", "init_normalizer", "kl_between",
    "kl_to_prior", "lower_confidence_bound", "make_policy_reward", "make_reward_model",
    "map_loss", "mean_reward",
    "mle_loss", "normalize", "num_labels", "posterior_scale", "posterior_std", "predict_members",
    "preference_log_likelihood", "preference_log_probs", "preference_loss",
    "preference_probability", "reward_inputs", "sample_batch", "segment_return",
    "update_normalizer",
]
