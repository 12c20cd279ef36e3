"""Loss curve of a training run: one row per epoch, written as CSV and drawn as PNG.

It holds no wall-clock time, so the same training gives the same bytes (the log has each epoch's time)."""

from __future__ import annotations

import io

from stages.core.plots import pyplot

CURVE_FIELDS = (
    "epoch", "global_step", "lr", "train_loss", "train_chamfer", "train_l1", "train_bce", "val_cd"
)


def curve_png(rows: list[dict[str, float]], identity_cd: float) -> bytes:
    """Training loss and validation Chamfer distance (m^2) per epoch, with the Identity forecast's CD."""
    plt = pyplot()
    epochs = [r["epoch"] for r in rows]
    fig, (ax_loss, ax_cd) = plt.subplots(1, 2, figsize=(10, 4))
    ax_loss.plot(epochs, [r["train_loss"] for r in rows], marker="o", label="train objective")
    ax_loss.plot(epochs, [r["train_chamfer"] for r in rows], marker="o", label="train CD per frame")
    ax_loss.set(xlabel="epoch", ylabel="loss", title="training", yscale="log")
    ax_loss.legend()
    ax_cd.plot(epochs, [r["val_cd"] for r in rows], marker="o", label="SPFNet")
    ax_cd.axhline(identity_cd, color="gray", linestyle="--", label="Identity")
    ax_cd.set(xlabel="epoch", ylabel="CD (m$^2$)", title="validation Chamfer distance", yscale="log")
    ax_cd.legend()
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    return buffer.getvalue()
