"""Keypoint transformer T_R and 2D head T_Y (DETR style; paper Sec. 5).

The stride-16 backbone map is projected to ``d_model`` channels, flattened into tokens and given
2D sine positional encodings (DETR's ``PositionEmbeddingSine``, normalised, temperature 1e4). A
post-norm transformer encoder runs over the tokens; a decoder with one learned query per *global*
keypoint (K = sum of the categories' keypoint counts) cross-attends to the encoder memory. All K
queries are processed jointly whatever the sample's category; masks downstream pick the sample's
keypoints. Each query has a learned positional embedding, added to the queries and keys of every
attention as in DETR, and a learned content embedding used as the decoder input (as in Deformable
DETR; DETR's all-zero decoder input would leave the first self-attention without gradient).

T_Y, a 3-layer MLP, maps each query feature to 2D; a sigmoid gives normalised image coordinates
in [0, 1] (x right, y down; ``x_n = (x_pix + 0.5) / W``).

The lifter's **context vector** ``(B, C)`` is a linear projection of the mean of the sample's
class-masked query features.
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class TransformerOutputs(NamedTuple):
    """Outputs of :class:`KeypointTransformer`.

    Attributes:
        keypoints_2d: ``(B, K, 2)`` normalised [0, 1] coordinates for all K global keypoints.
        query_features: ``(B, K, d_model)`` decoder output per query.
        context: ``(B, C)`` context vector for the lifter (``C = context_dim``; ``(B, 0)`` if 0).
    """

    keypoints_2d: Tensor
    query_features: Tensor
    context: Tensor


def sine_position_encoding(
    height: int, width: int, dim: int, *, dtype: torch.dtype, device: torch.device
) -> Tensor:
    """DETR's normalised 2D sine positional encoding.

    Args:
        height, width: size of the feature map.
        dim: encoding size (even); the first half encodes y, the second x.

    Returns:
        ``(height * width, dim)`` encodings in row-major token order.
    """
    if dim % 2:
        raise ValueError(f"d_model must be even for the sine encoding, got {dim}")
    n_feats = dim // 2
    scale, eps, temperature = 2 * math.pi, 1e-6, 10000.0
    y = torch.arange(1, height + 1, dtype=dtype, device=device)
    x = torch.arange(1, width + 1, dtype=dtype, device=device)
    y = y / (y[-1] + eps) * scale
    x = x / (x[-1] + eps) * scale
    i = torch.arange(n_feats, dtype=dtype, device=device)
    dim_t = temperature ** (2 * torch.div(i, 2, rounding_mode="floor") / n_feats)

    def encode(v: Tensor) -> Tensor:  # (N,) -> (N, n_feats), interleaved sin / cos
        p = v[:, None] / dim_t
        return torch.stack((p[:, 0::2].sin(), p[:, 1::2].cos()), dim=2).flatten(1)

    pos_y = encode(y)[:, None, :].expand(height, width, n_feats)
    pos_x = encode(x)[None, :, :].expand(height, width, n_feats)
    return torch.cat((pos_y, pos_x), dim=-1).reshape(height * width, dim)


class EncoderLayer(nn.Module):
    """DETR post-norm encoder layer; positions are added to queries and keys."""

    def __init__(self, d_model: int, n_heads: int, dim_feedforward: int, dropout: float):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d_model, n_heads, dropout=dropout, batch_first=True)
        self.linear1 = nn.Linear(d_model, dim_feedforward)
        self.linear2 = nn.Linear(dim_feedforward, d_model)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.dropout = nn.Dropout(dropout)

    def forward(self, src: Tensor, pos: Tensor) -> Tensor:
        """Args: src ``(B, N, d)``, pos ``(1, N, d)``. Returns ``(B, N, d)``."""
        q = k = src + pos
        src = self.norm1(src + self.dropout(self.self_attn(q, k, src, need_weights=False)[0]))
        ffn = self.linear2(self.dropout(F.relu(self.linear1(src))))
        return self.norm2(src + self.dropout(ffn))


class DecoderLayer(nn.Module):
    """DETR post-norm decoder layer: self-attention over queries, cross-attention, FFN."""

    def __init__(self, d_model: int, n_heads: int, dim_feedforward: int, dropout: float):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d_model, n_heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d_model, n_heads, dropout=dropout, batch_first=True)
        self.linear1 = nn.Linear(d_model, dim_feedforward)
        self.linear2 = nn.Linear(dim_feedforward, d_model)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.norm3 = nn.LayerNorm(d_model)
        self.dropout = nn.Dropout(dropout)

    def forward(self, tgt: Tensor, memory: Tensor, pos: Tensor, query_pos: Tensor) -> Tensor:
        """Args: tgt ``(B, K, d)``, memory ``(B, N, d)``, pos ``(1, N, d)``, query_pos
        ``(1, K, d)``. Returns ``(B, K, d)``.
        """
        q = k = tgt + query_pos
        tgt = self.norm1(tgt + self.dropout(self.self_attn(q, k, tgt, need_weights=False)[0]))
        attn = self.cross_attn(tgt + query_pos, memory + pos, memory, need_weights=False)[0]
        tgt = self.norm2(tgt + self.dropout(attn))
        ffn = self.linear2(self.dropout(F.relu(self.linear1(tgt))))
        return self.norm3(tgt + self.dropout(ffn))


class MLP(nn.Module):
    """DETR's MLP: ``n_layers`` linear layers with ReLU between them."""

    def __init__(self, d_in: int, d_hidden: int, d_out: int, n_layers: int = 3):
        super().__init__()
        dims = [d_in] + [d_hidden] * (n_layers - 1) + [d_out]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(dims))

    def forward(self, x: Tensor) -> Tensor:
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = F.relu(x)
        return x


class KeypointTransformer(nn.Module):
    """T_R (encoder-decoder with K keypoint queries) plus T_Y (2D head) and the context vector.

    Args:
        in_channels: channels of the stride-16 backbone map.
        num_keypoints: K, the global keypoint count (one query each).
        d_model, n_heads, n_encoder_layers, n_decoder_layers, dim_feedforward, dropout: DETR's
            transformer hyper-parameters.
        context_dim: size C of the context vector (0: none).
    """

    def __init__(
        self,
        in_channels: int,
        num_keypoints: int,
        d_model: int = 128,
        n_heads: int = 4,
        n_encoder_layers: int = 2,
        n_decoder_layers: int = 2,
        dim_feedforward: int = 256,
        dropout: float = 0.1,
        context_dim: int = 64,
    ):
        super().__init__()
        if n_decoder_layers < 1:
            raise ValueError(f"the keypoint decoder needs >= 1 layer, got {n_decoder_layers}")
        self.num_keypoints = num_keypoints
        self.d_model = d_model
        self.input_proj = nn.Conv2d(in_channels, d_model, 1)
        self.encoder = nn.ModuleList(
            EncoderLayer(d_model, n_heads, dim_feedforward, dropout)
            for _ in range(n_encoder_layers)
        )
        self.decoder = nn.ModuleList(
            DecoderLayer(d_model, n_heads, dim_feedforward, dropout)
            for _ in range(n_decoder_layers)
        )
        self.decoder_norm = nn.LayerNorm(d_model)
        self.query_embed = nn.Embedding(num_keypoints, d_model)  # positional part
        self.query_content = nn.Embedding(num_keypoints, d_model)  # decoder input
        self.keypoint_head = MLP(d_model, d_model, 2, 3)  # T_Y
        self.context_proj = nn.Linear(d_model, context_dim) if context_dim > 0 else None
        self._reset_parameters()

    def _reset_parameters(self) -> None:
        # DETR: Xavier for the transformer's matrices.
        for layer in [*self.encoder, *self.decoder]:
            for p in layer.parameters():
                if p.dim() > 1:
                    nn.init.xavier_uniform_(p)

    def forward(self, feature16: Tensor, class_mask: Tensor) -> TransformerOutputs:
        """Args:
            feature16: ``(B, C16, h, w)`` stride-16 backbone map.
            class_mask: ``(B, K)`` bool, the sample's category keypoints (for the context only).

        Returns:
            :class:`TransformerOutputs`.
        """
        b, _, h, w = feature16.shape
        src = self.input_proj(feature16).flatten(2).transpose(1, 2)  # (B, h*w, d)
        pos = sine_position_encoding(h, w, self.d_model, dtype=src.dtype, device=src.device)
        pos = pos[None]  # (1, h*w, d)
        memory = src
        for layer in self.encoder:
            memory = layer(memory, pos)  # (B, h*w, d)
        query_pos = self.query_embed.weight[None]  # (1, K, d)
        tgt = self.query_content.weight[None].expand(b, -1, -1)  # (B, K, d)
        for layer in self.decoder:
            tgt = layer(tgt, memory, pos, query_pos)  # (B, K, d)
        query_features = self.decoder_norm(tgt)  # (B, K, d)
        keypoints_2d = self.keypoint_head(query_features).sigmoid()  # (B, K, 2)
        if self.context_proj is None:
            context = query_features.new_zeros(b, 0)
        else:
            weights = class_mask.to(query_features.dtype)[..., None]  # (B, K, 1)
            pooled = (query_features * weights).sum(1) / weights.sum(1).clamp_min(1.0)  # (B, d)
            context = self.context_proj(pooled)  # (B, C)
        return TransformerOutputs(keypoints_2d, query_features, context)
