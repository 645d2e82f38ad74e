"""The production PyTorch model: the reference's function as a trainable, deployable `nn.Module`.

    from mmtp.spec import Config, init_weights
    from mmtp.torch_impl import MultiModalTransformer, batch_to_tensors, loss, evaluate

    model = MultiModalTransformer(Config()).load_canonical(init_weights(Config(), seed=0)).eval()
    x = batch_to_tensors(batch)                       # NumPy batch -> tensors
    out = model(x["agents"], x["agents_mask"], x["lanes"], x["lane_attributes"], x["lanes_mask"])
    terms = loss(out["trajectories"], out["scores"], x["future"])
    metrics = evaluate(out["trajectories"], x["future"], out["probabilities"])

    from mmtp.torch_impl import Predictor             # a trained model asked about a scene, now
    prediction = Predictor.from_checkpoint("runs/av2/best.pt")(scene, "car-7", step=49)

Modules: `layers` (attention in its literal and fast formulations, multi-modal attention, the
single-bias LSTM, FFN, encoder block, MLP), `model` (the encoders, decoders and the whole
model), `bridge` (canonical weights <-> state_dict), `loss`, `metrics`, `batch`, `predictor` (online
prediction in the city frame: `Predictor`).
"""

from .batch import batch_to_tensors
from .bridge import canonical_to_state_dict, state_dict_to_canonical
from .loss import loss
from .metrics import evaluate
from .model import MultiModalTransformer
from .predictor import Prediction, Predictions, Predictor

__all__ = ["MultiModalTransformer", "Prediction", "Predictions", "Predictor", "batch_to_tensors",
           "canonical_to_state_dict", "evaluate", "loss", "state_dict_to_canonical"]
