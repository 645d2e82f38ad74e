"""A run killed with SIGKILL mid-epoch and resumed ends bit-identical to one never interrupted."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import torch

from mmtp.scenes import synthetic_samples
from mmtp.spec import small_config
from mmtp.torch_impl.training import TrainSettings, load_checkpoint, train

SAMPLES, BATCH, EPOCHS = 24, 4, 8  # 6 steps per epoch, 48 in all


def _command(out, config_path, resume=False):
    return [sys.executable, "-m", "mmtp", "train", "--synthetic", str(SAMPLES), "--config", str(config_path),
            "--out", str(out), "--batch-size", str(BATCH), "--epochs", str(EPOCHS), "--lr", "1e-3",
            "--lr-halving-epochs", "3", "--checkpoint-every", "1", "--threads", "1", "--no-progress"] + (
        ["--resume"] if resume else [])


def test_sigkill_mid_epoch_then_resume_is_bit_identical(tmp_path):
    config = small_config()  # dropout 0.1: the resumed dropout masks must be the same too
    config_path = tmp_path / "config.json"
    config_path.write_text(config.to_json())
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK")}

    killed = tmp_path / "killed"
    proc = subprocess.Popen(_command(killed, config_path), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    seen = None
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            ckpt = load_checkpoint(killed / "last.pt")
        except (FileNotFoundError, ValueError):
            time.sleep(0.01)
            continue
        if ckpt.step >= 8 and ckpt.sampler["batch_in_epoch"] > 0:  # inside the second epoch or later
            seen = ckpt.step
            proc.send_signal(signal.SIGKILL)
            break
        time.sleep(0.01)
    proc.wait(timeout=60)
    assert seen is not None, f"the run ended before it could be killed: {proc.stderr.read().decode()[-2000:]}"
    assert proc.returncode == -signal.SIGKILL
    at_kill = load_checkpoint(killed / "last.pt")
    assert at_kill.step < EPOCHS * SAMPLES // BATCH  # really interrupted

    resumed = subprocess.run(_command(killed, config_path, resume=True), env=env, capture_output=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr.decode()[-2000:]

    # the same run, never interrupted, in this process
    threads = torch.get_num_threads()
    reference = train(config, TrainSettings(batch_size=BATCH, epochs=EPOCHS, learning_rate=1e-3, lr_halving_epochs=3,
                                            threads=1),
                      synthetic_samples(config, SAMPLES, 0), out_dir=tmp_path / "straight", progress=False)
    assert torch.get_num_threads() == threads  # the run's thread count did not leak out of it
    final = load_checkpoint(killed / "last.pt")
    assert final.step == reference.step == EPOCHS * SAMPLES // BATCH
    straight = reference.model.state_dict()  # the served weights: the moving average's
    assert final.ema and final.served_weights.keys() == straight.keys()
    different = [k for k in straight if not torch.equal(final.served_weights[k], straight[k])]
    assert different == []
    # and the log: one line per epoch, the same losses
    lines = [json.loads(s) for s in (killed / "metrics.jsonl").read_text().splitlines()]
    assert [d["epoch"] for d in lines] == list(range(EPOCHS))
    assert [d["loss"] for d in lines] == [d["loss"] for d in reference.history]
