"""Query selection: which segment pairs to label (the seed's section 4.2 and Algorithm 1).

- ``info_gain``: the method. IG = sum_mu p_psi(mu) KL(q(phi'_mu) || q(phi)), phi'_mu one update
  on the label mu; VIME's second-order estimator or a gradient step with the exact KL; one
  backward pass per posterior sample shared by the three outcomes; ``info_gain_reference`` is
  the per-pair autodiff oracle. ``info_gain_segments``: the same scores of the pairs
  ``segments[index]`` (segments [m, T, D], index [N, 2]) from one backward pass per segment and
  sample, grad d = G(sigma^i) - G(sigma^j), instead of one per pair; for the second-order
  estimator each pair's KL is then an S x S quadratic form in one Gram matrix of all m S
  gradients (``method="gram"``).
- ``laplace_gain``: the same one-step expected KL on the Bayesian last layer
  (``reward.laplace``), in closed form: a rank-one Newton update of a full-covariance Gaussian;
  ``laplace_joint_select`` picks a batch greedily by each pair's gain given the earlier picks.
- ``bald``: the exact mutual information I(mu; theta) from posterior samples
  (``bald_segments``: from the segments' returns); ``bald_members``: the same with an
  ensemble's members as equally weighted particles, where it is exactly the expected KL of the
  Bayesian update of their weights.
- ``epig``: the expected predictive information gain, what a label tells about the labels of
  target pairs drawn from the round's candidates (Bickford Smith et al. 2023), <= BALD.
- ``baselines``: uniform random and ensemble disagreement (Christiano et al. 2017;
  ``ensemble_disagreement_segments``: from the segments' returns).
- ``label_model``: the three-outcome label model p_psi(mu | sigma^1, sigma^2), Davidson ties on
  the posterior predictive, psi fitted by maximum likelihood.
- ``posterior``: the S posterior samples every scorer shares (one noise draw per call).
- ``candidates``: segments cut from rollouts, their pairs, top-t selection without repeats
  (or greedy, discounting pairs that reuse a chosen segment: ``select_diverse``; or a draw with
  probability proportional to score^beta: ``power_scores``).
- ``selector``: ``make_query_selector(QueryConfig, RewardConfig) -> QuerySelector``.

Every scorer takes candidate pairs [N, 2, T, D], or (``*_segments``) m segments [m, T, D] and
the pairs' indices [N, 2], and works through them in chunks, so memory does not grow with N
beyond the [N] scores (the segment scorers hold per-segment results, [m, S] returns and for
information gain [m, S, |theta|] gradients and their [m S, m S] Gram matrix, set by m).
``QuerySelector.select`` uses the segment scorers.
"""

from infomax.query.bald import (bald, bald_members, bald_members_segments, bald_segments,
                                mutual_information)
from infomax.query.baselines import (ensemble_disagreement, ensemble_disagreement_segments,
                                     random_scores)
from infomax.query.candidates import (Segments, cut_segments, gather_pairs, num_all_pairs,
                                      pair_indices, power_scores, select_diverse,
                                      select_top, unrank_pairs)
from infomax.query.epig import epig, epig_segments, predictive_information, target_subset
from infomax.query.info_gain import (InfoGainTerms, gradient_step_kl, info_gain,
                                     info_gain_reference, info_gain_segments, info_gain_terms,
                                     info_gain_terms_from_noise, info_gain_terms_from_segments,
                                     info_gain_terms_segments, kl_hessian_diag, second_order_kl)
from infomax.query.laplace_gain import (laplace_gain, laplace_gain_reference,
                                        laplace_gain_segments, laplace_joint_select,
                                        rank_one_kls)
from infomax.query.label_model import (LEFT_OUTCOME, NUM_OUTCOMES, RIGHT_OUTCOME, TIE_OUTCOME,
                                       LabelModel, fit_label_model,
                                       fit_label_model_particles, fit_log_tie, outcome_curvature,
                                       index_difference, init_label_model, label_outcomes,
                                       outcome_log_probs, outcome_scores, predicted_return,
                                       predictive_log_probs, return_difference,
                                       return_differences, segment_returns, tie_log_likelihood)
from infomax.query.posterior import perturb, posterior_noise
from infomax.query.selector import Candidates, Query, QuerySelector, make_query_selector

__all__ = [
    "Candidates", "InfoGainTerms", "LEFT_OUTCOME", "LabelModel", "NUM_OUTCOMES", "Query",
    "QuerySelector", "RIGHT_OUTCOME", "Segments", "TIE_OUTCOME", "bald", "bald_members",
    "bald_members_segments", "bald_segments",
    "cut_segments", "ensemble_disagreement", "ensemble_disagreement_segments", "epig",
    "epig_segments",
    "fit_label_model", "fit_label_model_particles", "fit_log_tie", "gather_pairs",
    "gradient_step_kl", "index_difference",
    "info_gain", "info_gain_reference", "info_gain_segments", "info_gain_terms",
    "info_gain_terms_from_noise", "info_gain_terms_from_segments", "info_gain_terms_segments",
    "init_label_model", "kl_hessian_diag", "laplace_gain", "laplace_gain_reference",
    "laplace_gain_segments", "laplace_joint_select", "label_outcomes", "make_query_selector",
    "mutual_information", "num_all_pairs", "outcome_curvature", "outcome_log_probs",
    "outcome_scores",
    "pair_indices", "perturb", "posterior_noise", "power_scores", "predicted_return", "predictive_information",
    "predictive_log_probs",
    "random_scores", "rank_one_kls", "return_difference", "return_differences", "second_order_kl",
    "segment_returns", "select_diverse", "select_top", "target_subset", "tie_log_likelihood",
    "unrank_pairs",
]
