"""Train a `demograsp.speech.ConvKeywordClassifier` with PyTorch (development time only).

Why a separate script: users run the keyword network with numpy alone (the weights are an
npz of arrays); PyTorch is needed only to learn them. It lives in its own virtual
environment (`/work/main/.venv-torch`: `python3.11 -m venv .venv-torch && .venv-torch/bin/pip
install torch==2.13.0 numpy scipy scikit-learn && .venv-torch/bin/pip install --no-deps -e .`,
the CPU build), and the main environment calls it as a subprocess (`train_subprocess`, used
by `make_model.py --conv` and `benchmarks/bench_speech.py --methods conv`).

This module is the estimator's `fit`: `fit(X, y) -> ConvKeywordClassifier`, X the rows of
`speech.segment_windows` (as `speech.make_training_set(features="windows")` makes them).
Training: AdamW with a one-cycle learning rate, label smoothing, and on every batch a
random shift of the mel axis by up to `shift` bands (another vocal-tract length), up to two
frequency masks and one short time mask inside the first second (SpecAugment; never on the
end window, where erasing the final t would turn "start" into "star"); optionally (`stretch`)
a tempo perturbation of each example (`_stretch`). Batch norm is
folded into the convolutions at export. One thread (`torch.set_num_threads(1)`): the
development machine's two cores are shared.

    .venv-torch/bin/python src/demograsp/data/speech/train_conv.py --data XY.npz --out M.npz
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[3]
TORCH_PYTHON = ROOT / ".venv-torch" / "bin" / "python"

DEFAULTS = {"channels": (8, 16, 32), "hidden": 64, "epochs": 30, "batch": 128, "lr": 3e-3,
            "weight_decay": 1e-3, "dropout": 0.3, "label_smoothing": 0.1, "shift": 2,
            "freq_mask": 5, "time_mask": 4, "n_models": 1, "seed": 0, "threshold": 0.5,
            "end_smooth": 5, "onset_pre": 5, "stretch": 0.0}
# options of the training SET (speech.make_training_set), not of fit: callers pass them there;
# MODEL_KEYS go to both (the features and the model, which must compute them again)
DATA_KEYS = ("end_smooth", "onset_pre", "near_weight", "eq_db")
MODEL_KEYS = ("end_smooth", "onset_pre")


def split_params(params: dict) -> tuple[dict, dict]:
    """One recipe's options as (make_training_set keywords, fit keywords): DATA_KEYS go to
    the training set, MODEL_KEYS to fit as well (the model computes those features again)."""
    fit_kw = dict(params)
    data_kw = {k: fit_kw.pop(k) for k in DATA_KEYS if k in fit_kw}
    fit_kw.update({k: data_kw[k] for k in MODEL_KEYS if k in data_kw})
    return data_kw, fit_kw


def _net(n_classes: int, channels, hidden: int, input_shape, n_extra: int, dropout: float):
    import torch.nn as nn

    T, F = input_shape
    layers, c_in = [], 1
    for c in channels:
        layers += [nn.Conv2d(c_in, c, 3, padding=1), nn.BatchNorm2d(c), nn.ReLU(),
                   nn.MaxPool2d(2)]
        c_in = c
        T, F = T // 2, F // 2
    flat = c_in * T * F

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            self.conv = nn.Sequential(*layers)
            self.drop = nn.Dropout(dropout)
            self.fc1 = nn.Linear(flat + n_extra, hidden)
            self.fc2 = nn.Linear(hidden, n_classes)

        def forward(self, img, extra):
            import torch

            h = self.conv(img).flatten(1)
            h = torch.relu(self.fc1(self.drop(torch.cat([h, extra], dim=1))))
            return self.fc2(self.drop(h))

    return Net()


def _export(net) -> dict:
    """The network's arrays in ConvKeywordClassifier's layout, batch norm folded in."""
    import torch.nn as nn

    convs, mods = [], list(net.conv)
    for k, m in enumerate(mods):
        if isinstance(m, nn.Conv2d):
            bn = mods[k + 1]
            g = (bn.weight / (bn.running_var + bn.eps).sqrt()).detach().numpy()
            W = m.weight.detach().numpy() * g[:, None, None, None]
            b = (m.bias.detach().numpy() - bn.running_mean.numpy()) * g + bn.bias.detach().numpy()
            convs.append((W, b, (2, 2)))
    dense = [(fc.weight.detach().numpy().T, fc.bias.detach().numpy())
             for fc in (net.fc1, net.fc2)]
    return {"conv": convs, "dense": dense}


def _augment(img, rng: np.random.Generator, shift: int, freq_mask: int, time_mask: int,
             first_cols: int):
    """Random band shift (edges repeated), frequency masks and a time mask in the first
    `first_cols` columns, per example, in place on a torch tensor (n, 1, T, F)."""
    import torch

    n, _, T, F = img.shape
    if shift:
        s = rng.integers(-shift, shift + 1, n)
        idx = np.clip(np.arange(F)[None, :] - s[:, None], 0, F - 1)      # (n, F)
        img = torch.gather(img, 3, torch.as_tensor(idx)[:, None, None, :].expand(n, 1, T, F))
    mask = np.ones((n, 1, T, F), np.float32)
    for _ in range(2):
        if freq_mask:
            w = rng.integers(0, freq_mask + 1, n)
            f0 = rng.integers(0, F, n)
            band = (np.arange(F)[None, :] >= f0[:, None]) & \
                (np.arange(F)[None, :] < (f0 + w)[:, None])
            mask[:, 0] *= ~band[:, None, :]
    if time_mask:
        w = rng.integers(0, time_mask + 1, n)
        t0 = rng.integers(0, max(1, first_cols - time_mask), n)
        cols = (np.arange(T)[None, :] >= t0[:, None]) & (np.arange(T)[None, :] < (t0 + w)[:, None])
        mask[:, 0] *= ~cols[:, :, None]
    return img * torch.as_tensor(mask)


def _stretch(img, extra, rng: np.random.Generator, stretch: float, first_cols: int,
             end_cols: int, onset_col: float, end_col: float):
    """Tempo perturbation without a change of pitch or formants: each example's columns
    resampled (linear interpolation) by a factor in 1 ± `stretch` about the onset in the first
    window and about the segment's end in the end window (its last `end_cols` columns);
    what comes from outside a window is zero; the duration feature (extra[:, 0]) scales too.
    Speaking-rate jitter of the tracks (resampling) moves pitch and formants with the tempo;
    this moves the tempo alone."""
    import torch

    n, _, T, F = img.shape
    r = rng.uniform(1.0 - stretch, 1.0 + stretch, n)
    src = np.full((n, T), -1.0)
    for a0, a1, c in ((0, first_cols, onset_col), (T - end_cols, T, T - end_cols + end_col)):
        sc = c + (np.arange(a0, a1)[None, :] - c) / r[:, None]
        sc[(sc < a0) | (sc > a1 - 1)] = -1.0
        src[:, a0:a1] = sc
    valid = src >= 0
    pos = np.clip(src, 0, T - 1)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, T - 1)
    w = torch.as_tensor(((pos - lo) * valid).astype(np.float32))[:, None, :, None]
    v = torch.as_tensor(valid.astype(np.float32))[:, None, :, None]
    g_lo = torch.gather(img, 2, torch.as_tensor(lo)[:, None, :, None].expand(n, 1, T, F))
    g_hi = torch.gather(img, 2, torch.as_tensor(hi)[:, None, :, None].expand(n, 1, T, F))
    out = (g_lo * (1.0 - w) + g_hi * w) * v
    extra = extra.clone()
    extra[:, 0] = torch.clamp(extra[:, 0] * torch.as_tensor(r, dtype=extra.dtype), max=2.0)
    return out, extra


def fit(X: np.ndarray, y, *, input_shape=None, n_extra: int = 2, log=None, **params):
    """Train the ensemble on X (rows of `segment_windows`) and labels y; returns a
    `demograsp.speech.ConvKeywordClassifier` (numpy). end_smooth and onset_pre must be the
    values X was made with (`make_training_set`): the model carries them to detection;
    near_weight (a training-set option) is ignored here."""
    import torch
    import torch.nn.functional as Fn

    from demograsp import speech as S

    p = {**DEFAULTS, **{k: v for k, v in params.items() if v is not None}}
    torch.set_num_threads(1)
    T, F = input_shape or (S.CONV_T, S.N_MELS)
    first_cols = (S.FEAT_PRE + S.FEAT_LEN) // S.CONV_TPOOL
    end_cols = (S.END_PRE + S.END_POST) // S.CONV_TPOOL
    X = np.asarray(X, np.float32)
    classes, yi = np.unique(np.asarray(y).astype(str), return_inverse=True)
    img = torch.as_tensor(X[:, : T * F].reshape(-1, 1, T, F))
    extra = torch.as_tensor(X[:, T * F:T * F + n_extra])
    target = torch.as_tensor(yi, dtype=torch.long)
    nets = []
    for m in range(int(p["n_models"])):
        seed = int(p["seed"]) + m
        torch.manual_seed(seed)
        rng = np.random.default_rng(seed)
        net = _net(len(classes), tuple(p["channels"]), int(p["hidden"]), (T, F), n_extra,
                   float(p["dropout"]))
        opt = torch.optim.AdamW(net.parameters(), lr=float(p["lr"]),
                                weight_decay=float(p["weight_decay"]))
        steps = int(np.ceil(len(X) / int(p["batch"])))
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=float(p["lr"]),
                                                    total_steps=steps * int(p["epochs"]))
        t0 = time.perf_counter()
        for ep in range(int(p["epochs"])):
            net.train()
            order = torch.as_tensor(rng.permutation(len(X)))
            total = 0.0
            for k in range(steps):
                b = order[k * int(p["batch"]):(k + 1) * int(p["batch"])]
                xb, eb = img[b], extra[b]
                if float(p["stretch"]) > 0:
                    xb, eb = _stretch(xb, eb, rng, float(p["stretch"]), first_cols,
                                      end_cols, int(p["onset_pre"]) / S.CONV_TPOOL,
                                      S.END_PRE / S.CONV_TPOOL)
                xb = _augment(xb, rng, int(p["shift"]), int(p["freq_mask"]),
                              int(p["time_mask"]), first_cols)
                loss = Fn.cross_entropy(net(xb, eb), target[b],
                                        label_smoothing=float(p["label_smoothing"]))
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
                total += float(loss.detach()) * len(b)
            if log is not None:
                log(f"net {m + 1} epoch {ep + 1}/{p['epochs']}: loss {total / len(X):.4f} "
                    f"({time.perf_counter() - t0:.0f} s)")
        net.eval()
        nets.append(_export(net))
        # the numpy inference must give what the torch network gives
        k = min(64, len(X))
        with torch.no_grad():
            ref = torch.softmax(net(img[:k], extra[:k]), dim=1).numpy()
        got = S.ConvKeywordClassifier.from_arrays(classes, nets[-1:], (T, F),
                                                  n_extra).predict_proba(X[:k])
        if not np.allclose(got, ref, atol=1e-4):
            raise RuntimeError(f"numpy inference differs from torch by "
                               f"{np.abs(got - ref).max():.2g}")
    return S.ConvKeywordClassifier.from_arrays(classes, nets, (T, F), n_extra,
                                               threshold=float(p["threshold"]),
                                               end_smooth=int(p["end_smooth"]),
                                               onset_pre=int(p["onset_pre"]))


def train_subprocess(X: np.ndarray, y, out: str | Path, *, python: str | Path | None = None,
                     log: bool = True, **params) -> Path:
    """Run `fit` in the PyTorch environment (`python`, default .venv-torch) on X, y and
    save the model to `out`; called from the main environment, which has no torch."""
    py = Path(python) if python else TORCH_PYTHON
    if not py.is_file():
        from demograsp.errors import ConfigError

        raise ConfigError("no PyTorch environment to train the conv keyword model "
                          "(see data/speech/train_conv.py)", py)
    with tempfile.TemporaryDirectory(prefix="kwconv-") as tmp:
        data = Path(tmp) / "xy.npz"
        np.savez(data, X=np.asarray(X, np.float32), y=np.asarray(y).astype(str))
        cmd = [str(py), str(Path(__file__).resolve()), "--data", str(data), "--out", str(out),
               "--params", json.dumps({k: (list(v) if isinstance(v, tuple) else v)
                                       for k, v in params.items()})]
        env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
        subprocess.run(cmd, check=True, env=env,
                       stdout=None if log else subprocess.DEVNULL)
    return Path(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="npz with X (segment_windows rows) and y")
    ap.add_argument("--out", required=True)
    ap.add_argument("--params", default="{}", help="JSON of fit options (see DEFAULTS)")
    args = ap.parse_args(argv)
    with np.load(args.data, allow_pickle=False) as z:
        X, y = z["X"], z["y"]
    params = json.loads(args.params)
    t0 = time.perf_counter()
    model = fit(X, y, log=lambda s: print(s, file=sys.stderr, flush=True), **params)
    model.save(args.out)
    print(f"conv keyword model: {len(X)} segments, {len(model.classes_)} classes, "
          f"{time.perf_counter() - t0:.0f} s -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
