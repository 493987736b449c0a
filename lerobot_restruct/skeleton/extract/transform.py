"""The skeleton's feature transform in torch: raw observations -> the features its alphabet was fit on.

A skeleton extracted with ``feature_type="relative"`` or ``"learned"`` records how to recompute its
features in ``meta`` (``"feature_map"``, ``"state_encoder"``); the policy applies this module to the
concatenated ``feature_keys`` before the alphabet's z-score, so tracking and the controller see at
inference exactly what extraction clustered. ``"image"`` skeletons keep their conv encoder and PCA in
``meta["image_encoder"]``: ``ImageFeatureTransform`` maps the camera tensor the policy gets to the same
features. ``"state"`` skeletons have none of these keys: no transform.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812  (the usual torch alias)

from ..pmm import SkeletonError
from .features import RelativeFeatureMap
from .image_encoder import load_image_featurizer
from .learned_encoder import load_state_featurizer

IMAGE_CHANNELS = 3  # the image encoder reads RGB frames


class FeatureTransform(nn.Module):
    """``x (B, raw_dim) -> features (B, out_dim)``: the relative-feature map, then the encoder (each optional)."""

    def __init__(self, feature_map: RelativeFeatureMap | None, encoder_state: dict[str, Any] | None) -> None:
        super().__init__()
        self.feature_map = feature_map
        # (kind, start in idx_a, size, start in idx_b, size in idx_b); a nearest term's b holds k objects.
        self.terms: list[tuple[str, int, int, int, int]] = []
        a, b, off = [], [], []
        for t in feature_map.terms if feature_map is not None else ():
            tb = list(t.b) if t.b else [-1] * len(t.a)
            self.terms.append((t.kind, len(a), len(t.a), len(b), len(tb)))
            a += list(t.a)
            b += tb
            off += list(t.offset) if t.offset else [0.0] * len(t.a)
        raw = feature_map.raw_dim if feature_map is not None else 0
        # index -1 reads the extra zero column (see RelativeFeatureMap.apply)
        self.register_buffer("idx_a", torch.tensor([i if i >= 0 else raw for i in a], dtype=torch.long), False)
        self.register_buffer("idx_b", torch.tensor([i if i >= 0 else raw for i in b], dtype=torch.long), False)
        self.register_buffer("offset", torch.tensor(off, dtype=torch.float32), False)
        # Not a submodule: the skeleton (config.json) is the single source of the encoder's weights, so they
        # stay out of the policy's state dict and its optimiser; _apply moves them with the module.
        self.__dict__["encoder"] = None
        if encoder_state is not None:
            feat = load_state_featurizer(encoder_state)
            self.__dict__["encoder"] = feat.model.requires_grad_(False)
            self.register_buffer("enc_mean", torch.tensor(feat.mean, dtype=torch.float32), False)
            self.register_buffer("enc_std", torch.tensor(feat.std, dtype=torch.float32), False)
        self.in_dim = raw if feature_map is not None else (self.encoder.in_dim if self.encoder is not None else 0)

    def _apply(self, fn: Any, recurse: bool = True) -> FeatureTransform:
        super()._apply(fn, recurse)
        if self.encoder is not None:
            self.encoder._apply(fn)
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.float()
        if self.feature_map is not None:
            xp = torch.cat([x, torch.zeros_like(x[:, :1])], dim=1)
            xa, xb = xp[:, self.idx_a], xp[:, self.idx_b]
            parts = []
            for kind, s, n, sb, nb in self.terms:
                if kind == "keep":
                    parts.append(xa[:, s : s + n])
                elif kind == "diff":
                    parts.append(xb[:, sb : sb + n] + self.offset[s : s + n] - xa[:, s : s + n])
                elif kind == "nearest":
                    objs = xb[:, sb : sb + nb].reshape(len(x), -1, n) - xa[:, None, s : s + n]
                    near = (objs * objs).sum(-1).argmin(dim=1)
                    parts.append(objs[torch.arange(len(x), device=x.device), near])
                else:
                    parts.append((xa[:, s : s + n] * xb[:, sb : sb + n]).sum(1, keepdim=True))
            x = torch.cat(parts, dim=1)
        if self.encoder is not None:
            self.encoder.eval()
            x = self.encoder((x - self.enc_mean) / self.enc_std)
        return x


class ImageFeatureTransform(nn.Module):
    """``images (B, 3, H, W)`` as the policy gets them -> the image skeleton's raw features ``(B, out_dim)``.

    Extraction encoded ``uint8 / 255`` frames, area-resized to the encoder's size (``image_encoder.preprocess``);
    the policy gets them normalised by its pre-processor (``x01 = x * pixel_scale + pixel_shift`` undoes it,
    per channel: ``set_pixel_normalisation``), then the same resize, the stored encoder and the stored PCA.
    A skeleton extracted with ``extraction.image.with_state`` records ``encoder_state["joined_state"]``
    (``{"key": "observation.state", "dim": d}``): ``forward(images, state)`` then appends the raw ``(B, d)``
    state to the image features, as extraction did (the policy's pre-processor leaves the state unnormalised).
    """

    reads_images = True  # the controller passes the camera tensor itself, not the flattened inputs

    def __init__(self, encoder_state: dict[str, Any]) -> None:
        super().__init__()
        featurizer = load_image_featurizer(encoder_state)
        # Not a submodule, as FeatureTransform's encoder: the skeleton is the single source of its weights.
        self.__dict__["encoder"] = featurizer.encoder.requires_grad_(False)
        self.image_size = int(featurizer.encoder.image_size)
        self.with_pca = featurizer.pca_components is not None
        if self.with_pca:
            self.register_buffer("pca_mean", torch.tensor(featurizer.pca_mean, dtype=torch.float32), False)
            self.register_buffer("pca_components", torch.tensor(featurizer.pca_components, dtype=torch.float32),
                                 False)
        self.image_dim = len(featurizer.pca_components) if self.with_pca else int(featurizer.encoder.latent_dim)
        joined = encoder_state.get("joined_state")
        self.joined_key: str | None = None if joined is None else str(joined["key"])
        self.joined_dim = 0 if joined is None else int(joined["dim"])
        self.out_dim = self.image_dim + self.joined_dim
        # Persistent: the pre-processor's image statistics are not in the skeleton; the checkpoint keeps them.
        # NaN until set_pixel_normalisation (or a checkpoint's state dict) gives them.
        self.register_buffer("pixel_scale", torch.full((IMAGE_CHANNELS,), float("nan")))
        self.register_buffer("pixel_shift", torch.full((IMAGE_CHANNELS,), float("nan")))

    def set_pixel_normalisation(self, scale: torch.Tensor, shift: torch.Tensor) -> None:
        """Per-channel ``(3,)`` affine map from the pre-processor's normalised pixels back to ``[0, 1]``."""
        with torch.no_grad():
            self.pixel_scale.copy_(torch.as_tensor(scale, dtype=torch.float32).reshape(IMAGE_CHANNELS))
            self.pixel_shift.copy_(torch.as_tensor(shift, dtype=torch.float32).reshape(IMAGE_CHANNELS))

    def _apply(self, fn: Any, recurse: bool = True) -> ImageFeatureTransform:
        super()._apply(fn, recurse)
        self.encoder._apply(fn)
        return self

    def forward(self, images: torch.Tensor, *states: torch.Tensor) -> torch.Tensor:
        """``images (B, 3, H, W)``, plus the joined ``(B, d)`` state when the skeleton has one -> ``(B, out_dim)``."""
        if len(states) != (self.joined_key is not None):
            raise SkeletonError(
                f"the image skeleton's features are the camera's"
                f"{f' joined with {self.joined_key!r} ({self.joined_dim} dims)' if self.joined_key else ''}, but "
                f"the transform got {len(states)} state tensor(s); pass the tensors of the skeleton's feature_keys"
            )
        if images.dim() != 4 or images.shape[1] != IMAGE_CHANNELS:
            raise SkeletonError(
                f"the image skeleton's encoder reads RGB frames [batch, 3, height, width], got a camera tensor of "
                f"shape {tuple(images.shape)}; feed the camera the skeleton was extracted from"
            )
        if bool(torch.isnan(self.pixel_scale).any()):
            raise SkeletonError(
                "the image skeleton's features need the pre-processor's image statistics, which this policy was "
                "built without; build it with the training dataset's stats (make_policy(cfg, ds_meta=...)) or load "
                "a trained checkpoint (RestructPolicy.from_pretrained)"
            )
        x = images.float() * self.pixel_scale[:, None, None] + self.pixel_shift[:, None, None]
        if x.shape[-2:] != (self.image_size, self.image_size):
            x = F.interpolate(x, size=(self.image_size, self.image_size), mode="area")
        self.encoder.eval()
        z = self.encoder(x)
        if self.with_pca:
            z = (z - self.pca_mean) @ self.pca_components.T
        if not states:
            return z
        state = states[0].reshape(states[0].shape[0], -1).to(z.dtype)
        if state.shape != (z.shape[0], self.joined_dim):
            raise SkeletonError(
                f"the image skeleton joins {self.joined_key!r} of {self.joined_dim} dims per frame, got a tensor of "
                f"shape {tuple(states[0].shape)} for {z.shape[0]} frames; feed the robot state the skeleton was "
                "extracted with"
            )
        return torch.cat([z, state], dim=1)


def feature_transform(meta: dict[str, Any]) -> FeatureTransform | ImageFeatureTransform | None:
    """The transform a skeleton's ``meta`` records, or ``None`` for raw-state features."""
    if meta.get("image_encoder") is not None:
        return ImageFeatureTransform(meta["image_encoder"])
    fmap = meta.get("feature_map")
    enc = meta.get("state_encoder")
    if fmap is None and enc is None:
        return None
    return FeatureTransform(None if fmap is None else RelativeFeatureMap.from_dict(fmap), enc)
