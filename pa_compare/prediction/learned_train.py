"""Training of the learned road predictor (``pa-compare train-predictor``): a mixture negative log-likelihood
over recorded scenes, with torch (the ``learn`` extra), exported to the numpy ``RoadMLP``.

torch is imported inside the functions only: importing this module (or the predictor the experiments
use, ``learned.py``) never needs it.

The loss of a sample with targets ``y_1..y_H`` (in the vehicle's frame) is
``-log sum_m pi_m prod_k N(y_k; mu_mk, L_mk L_mk^T)``, averaged over samples and divided by ``H``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pa_compare.prediction.learned import LearnedPredictorError, LearnedSettings, RoadMLP
from pa_compare.prediction.learned_data import Samples


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings (the defaults make the shipped weights)."""

    epochs: int = 30
    batch_size: int = 256
    learning_rate: float = 2e-3
    weight_decay: float = 1e-5
    seed: int = 0
    threads: int = 1  # 2 threads on the shared 2-core machine are 30x slower (oversubscription)
    validation_fraction: float = 0.1
    settings: LearnedSettings = field(default_factory=LearnedSettings)


def _torch():
    try:
        import torch
    except ImportError as error:
        raise LearnedPredictorError(
            "training the learned road predictor needs torch: pip install 'pa-compare[learn]' (torch==2.13.0, CPU)"
        ) from error
    return torch


def decode_torch(settings: LearnedSettings, raw, speeds):
    """The torch twin of ``learned.decode``: log weights ``(B, M)``, means ``(B, M, H, 2)``, the Cholesky
    diagonal ``(B, M, H, 2)`` and its off-diagonal ``(B, M, H)``."""
    torch = _torch()
    modes, horizon = settings.modes, settings.horizon_steps
    logits = raw[:, -modes:]
    body = raw[:, :-modes].reshape(len(raw), modes, horizon, 5)
    times = settings.dt_s * torch.arange(1, horizon + 1, dtype=raw.dtype)
    base_x = speeds[:, None, None] * times
    means = settings.position_scale_m * body[..., :2]
    means = torch.stack((means[..., 0] + base_x, means[..., 1]), dim=-1)
    std = torch.clamp(settings.min_std_m + torch.nn.functional.softplus(body[..., 2:4]), max=settings.max_std_m)
    rho = settings.max_correlation * torch.tanh(body[..., 4])
    diagonal = torch.stack((std[..., 0], torch.sqrt(1.0 - rho * rho) * std[..., 1]), dim=-1)
    return torch.log_softmax(logits, dim=1), means, diagonal, rho * std[..., 1]


def mixture_nll(settings: LearnedSettings, raw, speeds, targets):
    """The mean over samples of the mixture NLL divided by the horizon (nats per step)."""
    torch = _torch()
    log_weights, means, diagonal, off = decode_torch(settings, raw, speeds)
    error = targets[:, None] - means  # (B, M, H, 2)
    z1 = error[..., 0] / diagonal[..., 0]
    z2 = (error[..., 1] - off * z1) / diagonal[..., 1]
    log_density = -math.log(2.0 * math.pi) - torch.log(diagonal).sum(-1) - 0.5 * (z1 * z1 + z2 * z2)
    log_likelihood = torch.logsumexp(log_weights + log_density.sum(-1), dim=1)
    return -log_likelihood.mean() / settings.horizon_steps


def build_network(settings: LearnedSettings, feature_count: int | None = None):
    torch = _torch()
    sizes = [feature_count or settings.feature_count, *settings.hidden, settings.output_count]
    layers = []
    for k in range(len(sizes) - 1):
        layers.append(torch.nn.Linear(sizes[k], sizes[k + 1]))
        if k < len(sizes) - 2:
            layers.append(torch.nn.ReLU())
    network = torch.nn.Sequential(*layers)
    with torch.no_grad():  # start near constant velocity with a broad covariance
        network[-1].weight.mul_(0.1)
        network[-1].bias.zero_()
    return network


@dataclass(frozen=True)
class TrainResult:
    network: RoadMLP
    train_loss: tuple[float, ...]  # per epoch
    validation_loss: tuple[float, ...]
    seconds: float


def train(
    samples: Samples, config: TrainConfig = TrainConfig(), log: Callable[[str], None] | None = None
) -> TrainResult:
    """Fit the mixture network to ``samples`` (deterministic for a seed and thread count)."""
    torch = _torch()
    started = time.perf_counter()
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    settings = config.settings
    rng = np.random.default_rng(config.seed)
    count = len(samples.features)
    order = rng.permutation(count)
    validation = order[: max(1, int(config.validation_fraction * count))]
    training = order[len(validation) :]
    mean = samples.features[training].mean(axis=0)
    std = samples.features[training].std(axis=0)
    std = np.where(std > 1e-6, std, 1.0)
    x = torch.tensor((samples.features - mean) / std, dtype=torch.float32)
    y = torch.tensor(samples.targets, dtype=torch.float32)
    v = torch.tensor(samples.speeds, dtype=torch.float32)
    network = build_network(settings, samples.features.shape[1])
    optimiser = torch.optim.AdamW(network.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    batches = max(1, math.ceil(len(training) / config.batch_size))
    schedule = torch.optim.lr_scheduler.OneCycleLR(
        optimiser, max_lr=config.learning_rate, total_steps=config.epochs * batches
    )
    train_losses, validation_losses = [], []
    val_index = torch.tensor(validation)
    for epoch in range(config.epochs):
        network.train()
        shuffled = torch.tensor(rng.permutation(training))
        total = 0.0
        for b in range(batches):
            index = shuffled[b * config.batch_size : (b + 1) * config.batch_size]
            loss = mixture_nll(settings, network(x[index]), v[index], y[index])
            optimiser.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(network.parameters(), 5.0)
            optimiser.step()
            schedule.step()
            total += float(loss.detach()) * len(index)
        network.eval()
        with torch.no_grad():
            val = float(mixture_nll(settings, network(x[val_index]), v[val_index], y[val_index]))
        train_losses.append(total / len(training))
        validation_losses.append(val)
        if log is not None:
            log(f"epoch {epoch + 1:3d}/{config.epochs}: train NLL {train_losses[-1]:.3f}, validation NLL {val:.3f}")
    linear = [m for m in network if isinstance(m, torch.nn.Linear)]
    layers = tuple(
        (m.weight.detach().numpy().T.astype(np.float64).copy(), m.bias.detach().numpy().astype(np.float64).copy())
        for m in linear
    )
    # The numpy network sees float32-rounded weights once saved; round now so that it is the same model.
    layers = tuple((w.astype(np.float32).astype(float), b.astype(np.float32).astype(float)) for w, b in layers)
    exported = RoadMLP(settings, layers, mean.astype(np.float32).astype(float), std.astype(np.float32).astype(float))
    return TrainResult(exported, tuple(train_losses), tuple(validation_losses), time.perf_counter() - started)
