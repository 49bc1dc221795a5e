"""The compact translator's network (torch, the ``[translate]`` extra): a U-Net of
Conv-BatchNorm-ReLU blocks, max-pool down, bilinear up, skip concatenation and a sigmoid,
operators OpenCV's DNN module runs once exported (:func:`export_onnx`).

Input ``[N, 4, S, S]`` (sRGB photo and mask), output ``[N, 3, S, S]`` sRGB clay; ``S`` a
multiple of ``2 ** (len(widths) - 1)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import torch
from torch import nn
from torch.nn import functional as F

#: Channels per level of the default network (about 0.5 M parameters).
DEFAULT_WIDTHS = (16, 32, 64, 128)


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class ClayUNet(nn.Module):
    """Photo + mask -> clay.

    Args:
        widths: channels of each level, finest first.
    """

    def __init__(self, widths: Sequence[int] = DEFAULT_WIDTHS) -> None:
        super().__init__()
        self.widths = tuple(int(w) for w in widths)
        if len(self.widths) < 2 or min(self.widths) < 1:
            raise ValueError(f"ClayUNet: widths {widths!r} need at least two positive levels")
        self.down = nn.ModuleList()
        c = 4
        for w in self.widths:
            self.down.append(_block(c, w))
            c = w
        self.up = nn.ModuleList()
        for w in reversed(self.widths[:-1]):
            self.up.append(_block(c + w, w))
            c = w
        self.out = nn.Conv2d(c, 3, 1)

    @property
    def multiple(self) -> int:
        """Input sides must be multiples of this."""
        return 2 ** (len(self.widths) - 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for i, block in enumerate(self.down):
            if i:
                x = F.max_pool2d(x, 2)
            x = block(x)
            skips.append(x)
        for block, skip in zip(self.up, reversed(skips[:-1])):
            x = F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False)
            x = block(torch.cat([x, skip], 1))
        return torch.sigmoid(self.out(x))


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def export_onnx(model: ClayUNet, path: str | Path, size: int) -> Path:
    """Writes ``model`` (evaluation mode, batch norm folded by the exporter) as ONNX for
    ``[N, 4, size, size]`` inputs; the batch size may vary."""
    import warnings

    path = Path(path)
    was_training = model.training
    model.eval()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(model, (torch.zeros(1, 4, size, size),), str(path), dynamo=False,
                              input_names=["input"], output_names=["clay"], opset_version=17,
                              dynamic_axes={"input": {0: "n"}, "clay": {0: "n"}})
    finally:
        model.train(was_training)
    return path
