"""LSTM encoder-decoder trajectory forecaster, deterministic or stochastic (noise input, variety loss).

The encoder reads the M - 1 past displacements of a track (metres per frame, origin frame); the
decoder starts from the encoder state (mixed with a noise vector z ~ N(0, I) for the stochastic
variant) and emits N future displacements autoregressively; positions are the origin position plus
their running sum. The stochastic variant is trained with Social-GAN's variety loss (the best of
`train_samples` draws), so K draws at test time spread over plausible futures.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from stages.trajectories.lstm_config import LSTMConfig, TrainConfig


class TrajectoryLSTM(nn.Module):
    """Encoder-decoder over displacements: past (B, M, 2) metres -> future (B, N, 2) metres (absolute)."""

    def __init__(self, config: LSTMConfig) -> None:
        super().__init__()
        self.config = config
        self.embed = nn.Sequential(nn.Linear(2, config.embed), nn.ReLU())
        self.encoder = nn.LSTM(config.embed, config.hidden, batch_first=True)
        self.mix = nn.Linear(config.hidden + config.noise_dim, config.hidden)
        self.decoder = nn.LSTMCell(config.embed, config.hidden)
        self.out = nn.Linear(config.hidden, 2)

    def forward(self, past: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """past (B, M, 2), noise (B, noise_dim) or None (zeros) -> future positions (B, N, 2)."""
        disp = past[:, 1:] - past[:, :-1]  # (B, M-1, 2)
        _, (h, c) = self.encoder(self.embed(disp))
        h, c = h[0], c[0]
        if self.config.noise_dim:
            if noise is None:
                noise = torch.zeros(past.shape[0], self.config.noise_dim, dtype=past.dtype)
            h = torch.tanh(self.mix(torch.cat([h, noise], dim=1)))
        else:
            h = torch.tanh(self.mix(h))
        step = disp[:, -1]
        steps = []
        for _ in range(self.config.future):
            h, c = self.decoder(self.embed(step), (h, c))
            step = step + self.out(h)  # residual on the last displacement
            steps.append(step)
        return past[:, -1:, :] + torch.cumsum(torch.stack(steps, dim=1), dim=1)

    def sample(
        self, past: torch.Tensor, num_samples: int, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """K forecasts of past (B, M, 2) -> (B, K, N, 2); deterministic models repeat one forecast."""
        if not self.config.noise_dim:
            return self(past)[:, None].expand(-1, num_samples, -1, -1)
        batch = past.shape[0]
        noise = torch.randn(batch * num_samples, self.config.noise_dim, generator=generator, dtype=past.dtype)
        rep = past.repeat_interleave(num_samples, dim=0)
        return self(rep, noise).reshape(batch, num_samples, self.config.future, 2)


def _rotate(
    past: torch.Tensor, future: torch.Tensor, gen: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotate each example (B, *, 2) about its origin position by a random angle."""
    theta = torch.rand(past.shape[0], generator=gen, dtype=past.dtype) * 2 * np.pi
    c, s = torch.cos(theta), torch.sin(theta)
    rot = torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)  # (B, 2, 2)
    origin = past[:, -1:, :]
    return (past - origin) @ rot.transpose(1, 2) + origin, (future - origin) @ rot.transpose(1, 2) + origin


def variety_ade(
    model: TrajectoryLSTM,
    past: torch.Tensor,
    future: torch.Tensor,
    draws: int,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Mean over examples of the best-of-`draws` ADE (metres): past (B, M, 2), future (B, N, 2)."""
    pred = model.sample(past, draws, generator)  # (B, K, N, 2)
    ade = torch.linalg.norm(pred - future[:, None], dim=-1).mean(dim=-1)  # (B, K)
    return ade.min(dim=1).values.mean()


def train_lstm(
    past: np.ndarray,
    future: np.ndarray,
    config: LSTMConfig,
    train: TrainConfig,
    val_mask: np.ndarray | None = None,
) -> tuple[TrajectoryLSTM, dict]:
    """Train on examples past (E, M, 2), future (E, N, 2) metres -> (model, history dict).

    `val_mask` (E,) bool: the validation examples (for example those of held-out drives); None holds
    out a random `train.val_fraction` of the examples. The model of the last epoch is returned.
    History: per-epoch train ADE and validation ADE (best of `train_samples` for stochastic models).
    """
    if past.shape[0] < 2:
        raise ValueError(f"train_lstm: need at least 2 training examples, got {past.shape[0]}")
    torch.manual_seed(train.seed)
    gen = torch.Generator().manual_seed(train.seed)
    data_p = torch.as_tensor(past, dtype=torch.float32)
    data_f = torch.as_tensor(future, dtype=torch.float32)
    if val_mask is None:
        perm = torch.randperm(data_p.shape[0], generator=gen)
        num_val = round(train.val_fraction * data_p.shape[0])
        val_idx, train_idx = perm[:num_val], perm[num_val:]
    else:
        val_idx = torch.as_tensor(np.flatnonzero(val_mask))
        train_idx = torch.as_tensor(np.flatnonzero(~np.asarray(val_mask, bool)))
        num_val = val_idx.numel()
        if train_idx.numel() == 0:
            raise ValueError("train_lstm: every example is a validation example")
    model = TrajectoryLSTM(config)
    opt = torch.optim.Adam(model.parameters(), lr=train.lr)
    draws = train.train_samples if config.noise_dim else 1
    history: dict[str, list[float]] = {"train_ade": [], "val_ade": []}
    for _ in tqdm(range(train.epochs), desc="train forecaster", unit="epoch", leave=False):
        model.train()
        order = train_idx[torch.randperm(train_idx.numel(), generator=gen)]
        total, count = 0.0, 0
        for start in range(0, order.numel(), train.batch_size):
            idx = order[start : start + train.batch_size]
            p, f = data_p[idx], data_f[idx]
            if train.rotate:
                p, f = _rotate(p, f, gen)
            loss = variety_ade(model, p, f, draws, gen)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * idx.numel()
            count += idx.numel()
        history["train_ade"].append(total / max(count, 1))
        if num_val:
            model.eval()
            with torch.no_grad():
                history["val_ade"].append(
                    float(variety_ade(model, data_p[val_idx], data_f[val_idx], draws, gen))
                )
    model.eval()
    return model, history


def lstm_forecast(model: TrajectoryLSTM, past: np.ndarray, num_samples: int, seed: int = 0) -> np.ndarray:
    """Forecast filled past tracks (T, M, 2) metres -> (T, K, N, 2) float64 metres."""
    if past.shape[1] != model.config.past:
        raise ValueError(
            f"lstm_forecast: model reads {model.config.past} past frames, got {past.shape[1]}"
        )
    if past.shape[0] == 0:
        return np.zeros((0, num_samples, model.config.future, 2))
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        out = model.sample(torch.as_tensor(past, dtype=torch.float32), num_samples, gen)
    return out.double().numpy()


def save_model(model: TrajectoryLSTM) -> dict:
    """Checkpoint dictionary: config JSON and state dict (torch.save it)."""
    return {"config": model.config.model_dump(), "state_dict": model.state_dict()}


def load_model(checkpoint: dict) -> TrajectoryLSTM:
    """Rebuild a model from `save_model`'s dictionary, in eval mode."""
    model = TrajectoryLSTM(LSTMConfig(**checkpoint["config"]))
    model.load_state_dict(checkpoint["state_dict"])
    model.eval()
    return model
