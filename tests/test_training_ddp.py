"""Two processes on gloo (torchrun's environment variables, DistributedDataParallel) end with
identical weights, equal within float tolerance to one process reading the same global batches."""

from __future__ import annotations

import os
import socket

import torch
import torch.multiprocessing as mp

from mmtp.scenes import synthetic_samples
from mmtp.spec import small_config
from mmtp.torch_impl.training import TrainSettings, train

CONFIG = small_config().replace(dropout=0.0)  # dropout draws differ per process; the rest must not
SETTINGS = TrainSettings(batch_size=8, epochs=2, learning_rate=1e-3, shuffle="uniform", threads=1)
SAMPLES = 20  # 3 steps per epoch; the last global batch has 4 samples, 2 per process
STEPS = 6
# Parameters whose gradient is zero in exact arithmetic: a key bias adds q . b_k to every key's
# logit alike and a softmax ignores a common shift; the score decoder's output bias shifts all
# modes' scores alike. Their float gradients are rounding noise, which NAdam normalises into
# steps of up to about lr, so two summation orders (two processes or one) move them differently;
# they can only be held to that bound.
NULL_GRADIENT = ("agent_agent.attention.key.bias", "agent_map.attention.key.bias", "score_decoder.layers.3.bias")


def _worker(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    result = train(CONFIG, SETTINGS, synthetic_samples(CONFIG, SAMPLES, 0), progress=False)
    torch.save(result.model.state_dict(), os.path.join(out, f"rank{rank}.pt"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_gloo_processes_match_one(tmp_path):
    mp.start_processes(_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True, start_method="spawn")
    ranks = [torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in range(2)]
    single = train(CONFIG, SETTINGS, synthetic_samples(CONFIG, SAMPLES, 0), progress=False).model.state_dict()
    for name, value in single.items():
        assert torch.equal(ranks[0][name], ranks[1][name]), name  # DDP keeps the replicas identical
        gap = float((ranks[0][name] - value).abs().max())
        if name in NULL_GRADIENT:
            assert gap <= 2 * STEPS * SETTINGS.learning_rate, (name, gap)
        else:
            assert gap <= 1e-6 * max(1.0, float(value.abs().max())), (name, gap)
    # and the run did move the weights (equality of two untrained models would prove nothing)
    from mmtp.spec import init_weights
    from mmtp.torch_impl import MultiModalTransformer
    start = MultiModalTransformer(CONFIG).load_canonical(init_weights(CONFIG, 0)).state_dict()
    moved = max(float((single[n] - start[n]).abs().max()) for n in single)
    assert moved > 1e-3
