"""Two tiny skills over a CartPole-shaped box (4 values, 2 actions), made with numpy and the
safetensors package alone (no torch), and what they compute."""

from __future__ import annotations

import itertools

import numpy as np

OBS = 4


def mlp_tensors(rng, sizes):
    """A torch nn.Sequential(Linear, Tanh, Linear, ...) state_dict as numpy arrays."""
    tensors = {}
    for k, (n_in, n_out) in enumerate(itertools.pairwise(sizes)):
        tensors[f"{2 * k}.weight"] = rng.normal(0, 1, (n_out, n_in)).astype(np.float32)
        tensors[f"{2 * k}.bias"] = rng.normal(0, 0.1, n_out).astype(np.float32)
    return tensors


def nets():
    """ "left" always answers 0 (zero weights, output bias [1, -1]); "mlp" is a seeded random
    4-8-2 tanh network."""
    rng = np.random.default_rng(7)
    left = mlp_tensors(rng, [OBS, 8, 2])
    for k in left:
        left[k][...] = 0
    left["2.bias"][:] = [1, -1]
    return {"left": left, "mlp": mlp_tensors(rng, [OBS, 8, 2])}


def forward(tensors, x):
    """The network's outputs: tanh between the Linear layers."""
    layers = sorted({int(k.split(".")[0]) for k in tensors})
    h = np.asarray(x, dtype=np.float32)
    for n, k in enumerate(layers):
        h = tensors[f"{k}.weight"] @ h + tensors[f"{k}.bias"]
        if n < len(layers) - 1:
            h = np.tanh(h)
    return h


def action(tensors, x) -> int:
    return int(np.argmax(forward(tensors, x)))


def margin(tensors, x) -> float:
    logits = forward(tensors, x)
    return float(abs(logits[0] - logits[1]))


def observations(rng, tensors, want: int, n: int, least_margin: float = 0.05):
    """n observations on which `tensors` clearly chooses `want`."""
    out = []
    while len(out) < n:
        x = rng.normal(0, 1, OBS).astype(np.float32)
        if action(tensors, x) == want and margin(tensors, x) > least_margin:
            out.append(x)
    return out
