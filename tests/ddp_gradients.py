"""Gradients of one training batch through kstar's training path (``Optimisation.build``: accelerate's
``prepare``, ``accel.backward``), run by tests/test_policy.py's DDP gradient test either as one process over
both halves of the batch, or under ``torch.distributed.run`` as two gloo processes, one half each.

    python tests/ddp_gradients.py STORE OUT.pt             one process: the mean of the two halves' gradients
    python -m torch.distributed.run --nproc_per_node 2 tests/ddp_gradients.py STORE OUT.pt
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from accelerate import Accelerator

sys.path.insert(0, str(Path(__file__).parent))
from kstar.data.dataset import KeyframeDataset  # noqa: E402
from kstar.policy import preset  # noqa: E402
from kstar.policy.text import TextEncoder  # noqa: E402
from kstar.robots import load_robot  # noqa: E402
from kstar.train import Optimisation  # noqa: E402
from tiny import TINY  # noqa: E402

HALF = 4


def main(store: str, out: str) -> None:
    accel = Accelerator(cpu=True)
    cfg = preset("lowdim", "kstar", **TINY)
    ds = KeyframeDataset(store, cfg.data_spec(), load_robot("panda_pair"))
    text = TextEncoder()
    torch.manual_seed(0)  # the same initial weights in every process (DDP also broadcasts rank 0's)
    optim = Optimisation.build(cfg, ds, text.dim, None, 10, accel)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=2 * HALF, shuffle=False)))
    feats = text.encode(list(batch["instruction"]))
    halves = [accel.process_index] if accel.num_processes == 2 else [0, 1]
    for h in halves:
        part = {k: v[h * HALF : (h + 1) * HALF] if torch.is_tensor(v) else v[h * HALF : (h + 1) * HALF]
                for k, v in batch.items()}  # fmt: skip
        torch.manual_seed(100 + h)  # the half's diffusion noise and timesteps, the same in both modes
        loss = optim.model(part, feats[h * HALF : (h + 1) * HALF])["loss"]
        accel.backward(loss / len(halves))  # one process: the mean of the halves; DDP averages the ranks
    if accel.is_main_process:
        grads = {n: p.grad.detach().clone() for n, p in optim.unwrapped.named_parameters() if p.grad is not None}
        torch.save(grads, out)
    accel.wait_for_everyone()


if __name__ == "__main__":
    main(*sys.argv[1:3])
