"""The project's catalogue of plausible porting bugs: each a broken implementation the suite must catch.

`CATALOGUE` maps a bug's name to a `Bug`: its class (layers, masking, model semantics, loss,
metrics, precision, gradients), what it does, the check whose failure names it most
directly (`primary`, pinned by tests/test_conformance_broken.py in the CI profile), and its
witness: valid inputs on which it differs from the reference (tests/test_conformance_broken.py
shows the difference for each bug, independently of the suite). `BROKEN` maps each name to
its adapter factory, usable as `mmtp conform --impl broken_adapters:<name>` with tests/ on
the path (each name is also a module-level factory).

Forward-pass bugs re-wire the reference's own layers (tests/broken_forward.py); loss and
metric bugs are vectorised rewrites with one mistake; gradient bugs need autograd and
replace the torch adapter's loss (float64).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from broken_forward import FORWARD_BUGS, broken_forward
from mmtp.conformance.adapters.reference import ReferenceAdapter
from mmtp.reference.layers import softmax

CLASSES = ("layers", "masking", "model semantics", "input forms", "input values", "configuration", "loss", "metrics",
           "precision", "gradients")


@dataclass(frozen=True)
class Bug:
    name: str
    cls: str  # one of CLASSES
    kind: str  # forward | loss | metrics | gradients: what the witness calls
    doc: str
    primary: str  # the check that names it (it must fail in the CI profile)
    witness: str = "default"  # which witness inputs show it (tests/test_conformance_broken.py)
    dtype: type = field(default=np.float64)
    outcome: str = "failed"  # how its primary check ends: "failed", or "error" for a bug that raises on valid inputs


# ---- forward-pass bugs --------------------------------------------------------------------------

class BrokenForward(ReferenceAdapter):
    """The reference adapter with `broken_forward(bug)` as its forward pass."""

    def __init__(self, config, bug: str, dtype=np.float64):
        super().__init__(config)
        self.name = f"broken: {FORWARD_BUGS[bug] if bug else 'none (the re-wired reference)'}"
        self.bug, self.dtype = bug, dtype

    def forward(self, batch):
        if self.bug == "inputs_zeroed_in_place":
            batch = dict(batch)
            for key, mask in (("agents", "agents_mask"), ("lanes", "lanes_mask")):
                a = np.asarray(batch[key]).astype(self.dtype, copy=False)  # the caller's own array if it is float32
                a[~np.asarray(batch[mask])] = 0.0  # (and a read-only one raises)
                batch[key] = a
        with np.errstate(all="ignore"):  # NaN and overflow through the layers are the point of some bugs
            return broken_forward(self.weights, batch, self.config,
                                  None if self.bug == "inputs_zeroed_in_place" else self.bug, self.dtype)


# ---- loss bugs ----------------------------------------------------------------------------------

LOSS_BUGS = {
    "best_mode_by_ade": "the best mode (loss, gradients) is the one with the smallest ADE",
    "best_mode_last_on_tie": "an exact FDE tie goes to the last mode (argmin over the reversed modes)",
    "beta_ignored": "smooth-L1 with beta = 1 whatever beta is asked",
    "huber": "Huber (beta * smooth-L1) where the paper has smooth-L1: they coincide at beta = 1",
    "alpha_ignored": "the total loss with alpha = 0.5 whatever alpha is asked",
    "alpha_on_score": "alpha weighs the score loss instead of the trajectory loss",
    "trajectory_loss_all_modes": "the regression loss averaged over every mode, not the best one",
    "trajectory_loss_batch_sum": "the regression loss summed over the batch, not averaged",
    "trajectory_loss_per_step": "the regression loss divided by T, not 2T (summed over x and y)",
    "soft_targets_squared": "soft targets softmax(-FDE^2) instead of softmax(-FDE)",
    "score_loss_kl": "KL(p_gt || p) instead of the cross-entropy (they differ by H(p_gt))",
    "log_of_softmax": "log(softmax(s)) without the log-sum-exp: -inf once the logits spread past ~745",
    "soft_targets_no_shift": "soft targets exp(-FDE) / sum exp(-FDE) without the max-shift: 0 / 0 once every FDE "
                             "passes ~745 m",
    "alpha_zero_as_default": "alpha = alpha or 0.5: an alpha of 0 becomes the default",
    "numpy_scalars_ignored": "alpha and beta taken only as Python floats; a NumPy float32 or an int falls back to "
                             "the defaults 0.5 and 1",
}


def _displacements(y, g):
    d = y - g[:, None]
    return np.hypot(d[..., 0], d[..., 1])  # [B, M, T]


def broken_loss(trajectories, scores, future, alpha, beta, bug):
    """The training loss (the keys of `mmtp.reference.loss`) with the loss bug `bug`."""
    y, s, g = (np.asarray(a, dtype=np.float64) for a in (trajectories, scores, future))
    d = _displacements(y, g)
    fde, ade = d[..., -1], d.mean(axis=-1)  # [B, M]
    b, m, t, _ = y.shape
    rows = np.arange(b)
    if bug == "best_mode_by_ade":
        j = np.argmin(ade, axis=1)
    elif bug == "best_mode_last_on_tie":
        j = m - 1 - np.argmin(fde[:, ::-1], axis=1)
    else:
        j = np.argmin(fde, axis=1)
    if bug == "numpy_scalars_ignored":
        alpha, beta = (alpha if isinstance(alpha, float) else 0.5), (beta if isinstance(beta, float) else 1.0)
    be = 1.0 if bug == "beta_ignored" else beta

    def sl1(x):
        a = np.abs(x)
        if bug == "huber":
            return np.where(a < be, 0.5 * x * x, be * (a - 0.5 * be))
        return np.where(a < be, 0.5 * x * x / be, a - 0.5 * be)

    per_mode = sl1(y - g[:, None]).sum(axis=(2, 3)) / (t if bug == "trajectory_loss_per_step" else 2 * t)  # [B, M]
    per_sample = per_mode.mean(axis=1) if bug == "trajectory_loss_all_modes" else per_mode[rows, j]
    trajectory_loss = per_sample.sum() if bug == "trajectory_loss_batch_sum" else per_sample.mean()
    if bug == "soft_targets_no_shift":
        with np.errstate(all="ignore"):
            soft = np.exp(-fde) / np.exp(-fde).sum(axis=1, keepdims=True)
    else:
        soft = softmax(-(fde**2) if bug == "soft_targets_squared" else -fde, axis=1)
    with np.errstate(all="ignore"):
        if bug == "log_of_softmax":
            e = np.exp(s)
            log_p = np.log(e / e.sum(axis=1, keepdims=True))
        else:
            top = s.max(axis=1, keepdims=True)
            log_p = s - top - np.log(np.exp(s - top).sum(axis=1, keepdims=True))
        cross = -np.sum(soft * log_p, axis=1)
        if bug == "score_loss_kl":
            cross = cross + np.sum(np.where(soft > 0, soft * np.log(np.where(soft > 0, soft, 1.0)), 0.0), axis=1)
    score_loss = cross.mean()
    a = 0.5 if bug == "alpha_ignored" else (alpha or 0.5) if bug == "alpha_zero_as_default" else alpha
    total = a * score_loss + trajectory_loss if bug == "alpha_on_score" else score_loss + a * trajectory_loss
    return {"loss": total, "score_loss": score_loss, "trajectory_loss": trajectory_loss, "best_mode": j,
            "soft_targets": soft, "final_displacement_errors": fde}


class BrokenLoss(ReferenceAdapter):
    def __init__(self, config, bug):
        super().__init__(config)
        self.name, self.bug = f"broken: {LOSS_BUGS[bug]}", bug

    def loss(self, trajectories, scores, future, alpha=0.5, beta=1.0):
        return broken_loss(trajectories, scores, future, alpha, beta, self.bug)


# ---- metric bugs --------------------------------------------------------------------------------

METRIC_BUGS = {
    "miss_threshold_ge": "a miss is minFDE >= the threshold instead of >",
    "miss_threshold_fixed": "the miss threshold fixed at 2.0 m whatever is asked",
    "ranking_unstable": "modes ranked by reversing an ascending sort: equal probabilities in reverse order",
    "no_renormalisation": "brier-minFDE from the raw probability, not renormalised over the kept modes",
    "renormalised_over_all": "probabilities renormalised over all M modes instead of the kept K",
    "brier_not_squared": "brier-minFDE = minFDE + (1 - p) instead of (1 - p)^2",
    "min_ade_independent": "minADE is the smallest ADE of any mode, not the best-FDE mode's ADE",
    "k_ignored": "every submitted mode is scored, not the top K",
    "fde_second_last": "FDE measured at the second-to-last step",
    "best_mode_by_ade_metrics": "the metrics' best mode is the one with the smallest ADE",
    "renormalised_only_when_pruned": "probabilities renormalised only when modes were pruned (M > K), assumed to sum to 1 otherwise",
    "av2_normalised": "Argoverse 2's confidences normalised over the submitted modes, where av2 takes them as given "
                      "(at K = 1 the kept mode gets probability 1)",
    "av2_softmax_confidences": "Argoverse 2's confidences passed through a softmax instead of taken as given",
    "miss_threshold_zero_as_default": "miss_threshold = miss_threshold or 2.0: a threshold of 0 becomes the default",
    "numpy_k_ignored": "k taken only as a Python int; a NumPy integer falls back to the default 6",
}


def broken_metrics(trajectories, future, probabilities, k, miss_threshold, bug):
    """Argoverse 1's evaluator (the keys of `mmtp.reference.evaluate`) with the metric bug `bug`."""
    y, g = np.asarray(trajectories, dtype=np.float64), np.asarray(future, dtype=np.float64)
    b, m = y.shape[:2]
    if bug == "numpy_k_ignored" and not isinstance(k, int):
        k = 6
    if bug == "miss_threshold_zero_as_default":
        miss_threshold = miss_threshold or 2.0
    kept = m if bug == "k_ignored" else min(k, m)
    p = None if probabilities is None else np.asarray(probabilities, dtype=np.float64)
    if p is None:
        order = np.broadcast_to(np.arange(kept), (b, kept))
    elif bug == "ranking_unstable":
        order = np.argsort(p, axis=1, kind="stable")[:, ::-1][:, :kept]
    else:
        order = np.argsort(-p, axis=1, kind="stable")[:, :kept]
    rows = np.arange(b)
    d = _displacements(y[rows[:, None], order], g)  # [B, K, T]
    fde = d[..., -2] if bug == "fde_second_last" and d.shape[-1] > 1 else d[..., -1]
    ade = d.mean(axis=-1)
    pos = np.argmin(ade if bug == "best_mode_by_ade_metrics" else fde, axis=1)
    min_fde = fde[rows, pos]
    min_ade = ade.min(axis=1) if bug == "min_ade_independent" else ade[rows, pos]
    t = 2.0 if bug == "miss_threshold_fixed" else miss_threshold
    miss = min_fde >= t if bug == "miss_threshold_ge" else min_fde > t
    out = {"min_ade": min_ade, "min_fde": min_fde, "miss": miss, "best_mode": order[rows, pos],
           "minADE": float(min_ade.mean()), "minFDE": float(min_fde.mean()), "MR": float(miss.mean())}
    if p is not None:
        pk = p[rows[:, None], order]
        if bug == "renormalised_over_all":
            pk = pk / p.sum(axis=1, keepdims=True)
        elif bug == "renormalised_only_when_pruned":
            pk = pk / pk.sum(axis=1, keepdims=True) if kept < m else pk
        elif bug != "no_renormalisation":
            pk = pk / pk.sum(axis=1, keepdims=True)
        best_p = pk[rows, pos]
        brier = min_fde + ((1.0 - best_p) if bug == "brier_not_squared" else (1.0 - best_p) ** 2)
        out.update(best_probability=best_p, brier_min_fde=brier, **{"brier-minFDE": float(brier.mean())})
    return out


def broken_metrics_argoverse2(trajectories, future, probabilities, miss_threshold, bug):
    """Argoverse 2's evaluator (every mode, submitted order, probabilities as given) with `bug`."""
    y = np.asarray(trajectories, dtype=np.float64)
    m = y.shape[1]
    p = None if probabilities is None else np.asarray(probabilities, dtype=np.float64)
    if p is not None and bug == "av2_softmax_confidences":
        p = softmax(p, axis=1)
    out = broken_metrics(y, future, None, m, miss_threshold, None)  # every mode, in submitted order
    if p is not None:
        rows = np.arange(y.shape[0])
        best_p = p[rows, out["best_mode"]] / (p.sum(axis=1) if bug == "av2_normalised" else 1.0)
        brier = out["min_fde"] + (1.0 - best_p) ** 2
        out.update(best_probability=best_p, brier_min_fde=brier, **{"brier-minFDE": float(brier.mean())})
    return out


class BrokenMetrics(ReferenceAdapter):
    def __init__(self, config, bug):
        super().__init__(config)
        self.name, self.bug = f"broken: {METRIC_BUGS[bug]}", bug

    def metrics(self, trajectories, future, probabilities=None, k=6, miss_threshold=2.0, convention="argoverse1"):
        if convention == "argoverse2":
            bug = self.bug if self.bug.startswith("av2_") else None
            return broken_metrics_argoverse2(trajectories, future, probabilities, miss_threshold, bug)
        bug = None if self.bug.startswith("av2_") else self.bug
        return broken_metrics(trajectories, future, probabilities, k, miss_threshold, bug)


# ---- gradient bugs: need autograd -------------------------------------------------------------------

GRADIENT_BUGS = {
    "soft_targets_with_gradient": "p_gt = softmax(-FDE) not detached: the score loss pulls the trajectories",
    "best_mode_detached": "the best mode gathered from a detached copy: the regression loss sends no gradient",
    "scores_detached": "the score loss on detached scores (a detach copied from the soft targets)",
    "elu_derivative": "a hand-written ELU backward that returns 1 on the negative side (ReLU's complement)",
    "sigmoid_derivative": "a hand-written sigmoid backward sigma instead of sigma (1 - sigma): the LSTM's gates",
}


def _wrong_backward(bug):
    """A torch function with the right forward and the bug's backward (for F.elu or torch.sigmoid)."""
    import torch

    class Wrong(torch.autograd.Function):
        @staticmethod
        def forward(ctx, x, *args, **kwargs):
            y = torch.where(x > 0, x, torch.expm1(x)) if bug == "elu_derivative" else 1.0 / (1.0 + torch.exp(-x))
            ctx.save_for_backward(x, y)
            return y

        @staticmethod
        def backward(ctx, grad):
            x, y = ctx.saved_tensors
            local = torch.ones_like(x) if bug == "elu_derivative" else y  # the bugs: 1 for x <= 0, sigma
            return grad * local

    return lambda x, *args, **kwargs: Wrong.apply(x)


def broken_torch_loss(bug):
    import torch
    import torch.nn.functional as F

    def loss_fn(trajectories, scores, future, alpha=0.5, beta=1.0):
        future = future.to(trajectories.dtype)
        d = trajectories[:, :, -1] - future[:, None, -1]
        fde = torch.hypot(d[..., 0], d[..., 1])  # [B, M]
        best = torch.argmin(fde.detach(), dim=1)
        rows = torch.arange(trajectories.shape[0])
        source = trajectories.detach() if bug == "best_mode_detached" else trajectories
        trajectory_loss = F.smooth_l1_loss(source[rows, best], future, beta=beta)
        soft = torch.softmax(-fde if bug == "soft_targets_with_gradient" else -fde.detach(), dim=1)
        s = scores.detach() if bug == "scores_detached" else scores
        score_loss = torch.mean(-torch.sum(soft * torch.log_softmax(s, dim=1), dim=1))
        return {"loss": score_loss + alpha * trajectory_loss, "score_loss": score_loss,
                "trajectory_loss": trajectory_loss, "best_mode": best, "soft_targets": soft.detach(),
                "final_displacement_errors": fde.detach()}

    return loss_fn


def broken_gradients(config, bug):
    import torch

    from mmtp.conformance.adapters.pytorch import TorchAdapter

    if bug in ("elu_derivative", "sigmoid_derivative"):
        return _WrongBackward(config, bug)
    adapter = TorchAdapter(config, torch.float64)
    adapter.name = f"broken: {GRADIENT_BUGS[bug]}"
    adapter.loss_fn = broken_torch_loss(bug)
    return adapter


def _WrongBackward(config, bug):
    """The torch float64 adapter whose parameter gradients run with a wrong activation backward."""
    import contextlib

    import torch
    import torch.nn.functional as F

    from mmtp.conformance.adapters.pytorch import TorchAdapter

    class Adapter(TorchAdapter):
        name = f"broken: {GRADIENT_BUGS[bug]}"

        @contextlib.contextmanager
        def _patched(self):
            module, attr = (F, "elu") if bug == "elu_derivative" else (torch, "sigmoid")
            original = getattr(module, attr)
            setattr(module, attr, _wrong_backward(bug))
            try:
                yield
            finally:
                setattr(module, attr, original)

        def parameter_gradients(self, batch, alpha=0.5, beta=1.0):
            with self._patched():
                return super().parameter_gradients(batch, alpha=alpha, beta=beta)

    return Adapter(config, torch.float64)


# ---- the catalogue -----------------------------------------------------------------------------------

def _bugs() -> list[Bug]:
    f32 = np.float32
    forward = [
        ("relu", "layers", "equivalence.intermediates"), ("ffn_relu", "layers", "equivalence.intermediates"),
        ("conv_flipped", "layers", "equivalence.intermediates"), ("lstm_gate_order", "layers", "equivalence.intermediates"),
        ("lstm_forget_bias", "layers", "equivalence.intermediates"),
        ("lstm_first_output", "layers", "equivalence.intermediates"), ("ln_eps", "layers", "equivalence.outputs"),
        ("ln_unbiased", "layers", "equivalence.outputs"), ("ln_no_affine", "layers", "equivalence.outputs"),
        ("scale_model_width", "layers", "equivalence.attention"), ("no_scale", "layers", "equivalence.attention"),
        ("heads_interleaved", "layers", "equivalence.attention"), ("residual_dropped", "layers", "equivalence.outputs"),
        ("mean_pool", "layers", "equivalence.intermediates"), ("softmax_wrong_axis", "layers", "normalisation.map_attention"),
        ("heads_averaged", "layers", "equivalence.intermediates"),
        ("mask_ignored", "masking", "normalisation.agent_attention"), ("padding_not_cleared", "masking", "masking.agents"),
        ("mask_additive", "masking", "normalisation.map_attention"), ("self_loop_dropped", "masking", "equivalence.attention"),
        ("keys_waypoint_major", "masking", "equivalence.attention"),
        ("onehot_negative_index", "masking", "equivalence.intermediates"),
        ("sample_leak", "model semantics", "batch_independence.independence"),
        ("decoder_input_order", "model semantics", "equivalence.intermediates"),
        ("trajectory_reshape", "model semantics", "equivalence.outputs"),
        ("trajectory_cumsum", "model semantics", "equivalence.outputs"),
        ("probabilities_batch_axis", "model semantics", "normalisation.probabilities"),
        ("mode_axis_by_size", "model semantics", "normalisation.probabilities"),
        ("waypoints_of_config", "model semantics", "equivalence.outputs"),
        ("slots_of_paper", "model semantics", "equivalence.outputs"),
        ("recentred", "model semantics", "equivalence.outputs"),
    ]
    out = [Bug(name, cls, "forward", FORWARD_BUGS[name], primary) for name, cls, primary in forward]
    out += [Bug("softmax_no_shift", "precision", "forward", FORWARD_BUGS["softmax_no_shift"], "equivalence.outputs",
                witness="scaled", dtype=f32),
            Bug("probabilities_no_shift", "precision", "forward", FORWARD_BUGS["probabilities_no_shift"],
                "equivalence.outputs", witness="scaled", dtype=f32),
            Bug("float16_inputs", "precision", "forward", FORWARD_BUGS["float16_inputs"], "equivalence.outputs",
                witness="tolerance", dtype=f32),
            Bug("float64_in_float32", "precision", "forward", FORWARD_BUGS["float64_in_float32"],
                "equivalence.outputs", witness="tolerance"),
            Bug("log_of_softmax", "precision", "loss", LOSS_BUGS["log_of_softmax"], "loss.brute_force"),
            Bug("soft_targets_no_shift", "precision", "loss", LOSS_BUGS["soft_targets_no_shift"], "loss.brute_force"),
            Bug("inputs_zeroed_in_place", "input forms", "forward", FORWARD_BUGS["inputs_zeroed_in_place"],
                "determinism.inputs_unchanged", witness="in place", dtype=f32)]
    domain = {"gaps_forward_filled": "input values", "history_packed": "input values", "heading_wrapped": "input values",
              "strides_ignored": "input forms", "positions_as_float64": "input forms",
              "attributes_as_int64": "input forms", "unsigned_attributes_refused": "input forms"}
    raises = ("unsigned_attributes_refused", "attribute_classes_of_paper", "decoder_depth_of_paper", "strides_ignored",
              "positions_as_float64", "attributes_as_int64")  # garbage read from a buffer is refused downstream
    out += [Bug(name, cls, "forward", FORWARD_BUGS[name], "equivalence.outputs", witness="domain",
                outcome="error" if name in raises else "failed") for name, cls in domain.items()]
    out += [Bug(name, "configuration", "forward", FORWARD_BUGS[name], "equivalence.configurations", witness="configs",
                outcome="error" if name in raises else "failed")
            for name in ("ln_eps_keras", "state_of_paper", "waypoint_of_paper", "attribute_classes_of_paper",
                         "decoder_depth_of_paper")]
    loss = {"best_mode_by_ade": "loss.brute_force", "best_mode_last_on_tie": "loss.brute_force",
            "beta_ignored": "loss.brute_force", "huber": "loss.brute_force", "alpha_ignored": "loss.brute_force",
            "alpha_on_score": "loss.brute_force", "trajectory_loss_all_modes": "loss.brute_force",
            "trajectory_loss_batch_sum": "loss.brute_force", "trajectory_loss_per_step": "loss.brute_force",
            "soft_targets_squared": "loss.brute_force", "score_loss_kl": "loss.brute_force",
            "alpha_zero_as_default": "loss.brute_force", "numpy_scalars_ignored": "loss.brute_force"}
    out += [Bug(name, "loss", "loss", LOSS_BUGS[name], primary) for name, primary in loss.items()]
    metrics = {"miss_threshold_ge": "metrics.miss_threshold", "miss_threshold_fixed": "metrics.miss_threshold",
               "ranking_unstable": "metrics.ties", "no_renormalisation": "metrics.brute_force",
               "renormalised_over_all": "metrics.brute_force", "brier_not_squared": "metrics.brute_force",
               "min_ade_independent": "metrics.brute_force", "k_ignored": "metrics.mode_count",
               "fde_second_last": "metrics.brute_force", "best_mode_by_ade_metrics": "metrics.brute_force",
               "renormalised_only_when_pruned": "metrics.brute_force",
               "av2_normalised": "metrics.argoverse2", "av2_softmax_confidences": "metrics.argoverse2",
               "miss_threshold_zero_as_default": "metrics.brute_force", "numpy_k_ignored": "metrics.brute_force"}
    out += [Bug(name, "metrics", "metrics", METRIC_BUGS[name], primary) for name, primary in metrics.items()]
    gradients = {"soft_targets_with_gradient": "winner_take_all.soft_targets_no_gradient",
                 "best_mode_detached": "winner_take_all.loss_gradients",
                 "scores_detached": "winner_take_all.soft_targets_no_gradient",
                 "elu_derivative": "gradients.parameters", "sigmoid_derivative": "gradients.parameters"}
    out += [Bug(name, "gradients", "gradients", GRADIENT_BUGS[name], primary) for name, primary in gradients.items()]
    return out


CATALOGUE: dict[str, Bug] = {bug.name: bug for bug in _bugs()}


def factory(name: str):
    """The adapter factory `config -> adapter` of the catalogued bug `name` (named `name`, so that
    a report's reproduction line names the bug)."""
    bug = CATALOGUE[name]

    def make(config):
        if bug.kind == "forward":
            return BrokenForward(config, name, bug.dtype)
        if bug.kind == "loss":
            return BrokenLoss(config, name)
        if bug.kind == "metrics":
            return BrokenMetrics(config, name)
        return broken_gradients(config, name)

    make.__name__ = make.__qualname__ = name
    return make


BROKEN = {name: factory(name) for name in CATALOGUE}
globals().update({name: f for name, f in BROKEN.items()})  # --impl broken_adapters:<name>


def TorchAdapter64(config):
    """The torch float64 adapter, unbroken (the baseline of the gradient bugs' witnesses)."""
    import torch

    from mmtp.conformance.adapters.pytorch import TorchAdapter

    return TorchAdapter(config, torch.float64)


def correct_float32(config):
    """The re-wired reference in float32, no bug: the baseline of the float32 catalogue entries."""
    return BrokenForward(config, None, np.float32)


__all__ = ["BROKEN", "Bug", "CATALOGUE", "CLASSES", "broken_loss", "broken_metrics", "correct_float32", "factory"]
