"""Image features for the alphabet: a small conv autoencoder trained on the dataset's own frames.

No weights come from the internet: the encoder is trained here, on the demonstrations' frames
(CPU, a few epochs), and its bottleneck, optionally reduced by PCA (ENAP: 10 dims on the RGB
part), is the feature that is z-scored and clustered. Its weights travel with the skeleton in
``skeleton.meta["image_encoder"]`` (see ``encoder_state``/``load_image_featurizer``), so the
policy recomputes exactly the same features at inference.
"""

from __future__ import annotations

import base64
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save
from torch import nn
from torch.nn import functional as F
from tqdm.auto import tqdm

from ..pmm import SkeletonError
from .config import ExtractionConfig
from .rnn import torch_settings

ENCODER_FORMAT = "restruct-conv-ae-v1"


class ConvEncoder(nn.Module):
    """``(B, 3, S, S)`` float images in [0, 1] -> ``(B, latent_dim)``; three stride-2 convs and a linear layer."""

    def __init__(self, image_size: int = 64, latent_dim: int = 32) -> None:
        super().__init__()
        if image_size % 8:
            raise SkeletonError(f"image_size must be a multiple of 8, got {image_size}")
        self.image_size, self.latent_dim = image_size, latent_dim
        self.conv = nn.Sequential(
            nn.Conv2d(3, 16, 4, 2, 1), nn.ReLU(), nn.Conv2d(16, 32, 4, 2, 1), nn.ReLU(),
            nn.Conv2d(32, 32, 4, 2, 1), nn.ReLU(),
        )
        self.fc = nn.Linear(32 * (image_size // 8) ** 2, latent_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Encode (or decode) a batch."""
        return self.fc(self.conv(x).flatten(1))


class ConvDecoder(nn.Module):
    """Mirror of ``ConvEncoder``; only used for training."""

    def __init__(self, image_size: int = 64, latent_dim: int = 32) -> None:
        super().__init__()
        self.side = image_size // 8
        self.fc = nn.Linear(latent_dim, 32 * self.side**2)
        self.deconv = nn.Sequential(
            nn.ReLU(), nn.ConvTranspose2d(32, 32, 4, 2, 1), nn.ReLU(), nn.ConvTranspose2d(32, 16, 4, 2, 1),
            nn.ReLU(), nn.ConvTranspose2d(16, 3, 4, 2, 1),
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """Encode (or decode) a batch."""
        return torch.sigmoid(self.deconv(self.fc(z).view(-1, 32, self.side, self.side)))


def preprocess(images: np.ndarray, image_size: int) -> torch.Tensor:
    """``(N, H, W, 3)`` uint8 -> ``(N, 3, S, S)`` float in [0, 1] (area resize)."""
    x = torch.as_tensor(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float() / 255.0
    if x.shape[-2:] != (image_size, image_size):
        x = F.interpolate(x, size=(image_size, image_size), mode="area")
    return x


class ImageFeaturizer:
    """Frames -> raw alphabet features (encoder bottleneck, then the stored PCA); normalise with the alphabet."""

    def __init__(self, encoder: ConvEncoder, pca_mean: np.ndarray | None, pca_components: np.ndarray | None) -> None:
        self.encoder = encoder.eval()
        self.pca_mean, self.pca_components = pca_mean, pca_components

    @torch.no_grad()
    def __call__(self, images: np.ndarray, batch_size: int = 256) -> np.ndarray:
        """RGB images (N, H, W, 3), or one image -> their encoder features (PCA-reduced when fitted)."""
        images = np.asarray(images)
        if images.ndim == 3:
            images = images[None]
        if images.ndim != 4 or images.shape[-1] != 3:
            raise SkeletonError(f"images must be (N, H, W, 3) uint8, got shape {images.shape}")
        out = [
            self.encoder(preprocess(images[i : i + batch_size], self.encoder.image_size)).numpy()
            for i in range(0, len(images), batch_size)
        ]
        z = np.concatenate(out).astype(np.float64)
        if self.pca_components is not None:
            z = (z - self.pca_mean) @ self.pca_components.T
        return z.astype(np.float32)


def encoder_state(encoder: ConvEncoder, pca_mean: np.ndarray | None, pca_components: np.ndarray | None) -> dict:
    """JSON-able form: architecture arguments, base64 safetensors of the encoder's weights, the PCA."""
    tensors = {k: v.detach().contiguous() for k, v in encoder.state_dict().items()}
    return {
        "format": ENCODER_FORMAT,
        "image_size": encoder.image_size,
        "latent_dim": encoder.latent_dim,
        "weights_safetensors_b64": base64.b64encode(st_save(tensors)).decode("ascii"),
        "pca_mean": None if pca_mean is None else pca_mean.astype(float).tolist(),
        "pca_components": None if pca_components is None else pca_components.astype(float).tolist(),
    }


def load_image_featurizer(state: dict[str, Any]) -> ImageFeaturizer:
    """Rebuild the featurizer from ``encoder_state`` output (e.g. ``skeleton.meta["image_encoder"]``)."""
    if not isinstance(state, dict) or state.get("format") != ENCODER_FORMAT:
        raise SkeletonError(
            f"not an image encoder state of format {ENCODER_FORMAT!r}; pass skeleton.meta['image_encoder']"
        )
    enc = ConvEncoder(int(state["image_size"]), int(state["latent_dim"]))
    enc.load_state_dict(st_load(base64.b64decode(state["weights_safetensors_b64"])))
    mean = None if state.get("pca_mean") is None else np.asarray(state["pca_mean"], dtype=np.float64)
    comps = None if state.get("pca_components") is None else np.asarray(state["pca_components"], dtype=np.float64)
    return ImageFeaturizer(enc, mean, comps)


def encode_episodes(
    episodes: Sequence[Any], config: ExtractionConfig, progress: bool = True
) -> tuple[np.ndarray, dict[str, Any]]:
    """Train the autoencoder on all frames of ``episodes`` and return ``(features (N, d), encoder state)``."""
    missing = [ep.episode_index for ep in episodes if ep.images is None]
    if missing:
        raise SkeletonError(
            f"feature_type='image' but episodes {missing[:5]} have no images; read the dataset with images "
            "(extract_from_dataset does when feature_type='image') or use feature_type='state'"
        )
    frames = np.concatenate([ep.images for ep in episodes])
    with torch_settings(config.seed, config.num_threads):
        x = preprocess(frames, config.image.size)
        enc = ConvEncoder(config.image.size, config.image.latent_dim)
        dec = ConvDecoder(config.image.size, config.image.latent_dim)
        opt = torch.optim.Adam([*enc.parameters(), *dec.parameters()], lr=config.image.lr)
        gen = torch.Generator().manual_seed(config.seed)
        n = len(x)
        bar = tqdm(range(config.image.epochs), desc="image autoencoder", disable=not progress, leave=False)
        for _ in bar:
            perm = torch.randperm(n, generator=gen)
            total = 0.0
            for i in range(0, n, config.image.batch_size):
                batch = x[perm[i : i + config.image.batch_size]]
                loss = F.mse_loss(dec(enc(batch)), batch)
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(batch)
            bar.set_postfix(mse=f"{total / n:.4f}")
        enc.eval()
        with torch.no_grad():
            latent = torch.cat([enc(x[i : i + 256]) for i in range(0, n, 256)]).numpy().astype(np.float64)
    pca_mean = pca_components = None
    if 0 < config.image.pca_dims < latent.shape[1]:
        from sklearn.decomposition import PCA

        pca = PCA(n_components=config.image.pca_dims, svd_solver="full").fit(latent)
        pca_mean, pca_components = pca.mean_, pca.components_
    featurizer = ImageFeaturizer(enc, pca_mean, pca_components)
    # Features through the featurizer itself, so inference reproduces them exactly.
    feats = featurizer(frames)
    return feats, encoder_state(enc, pca_mean, pca_components)
