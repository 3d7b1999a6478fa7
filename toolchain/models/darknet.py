"""A PyTorch model built from a Darknet cfg, with Darknet's own semantics, weights and counts.

`DarknetModel(sections)` has one module per cfg layer, indexable by Darknet's layer index
(`model.layers[i]`), so pruning can address channels by layer and layer degradation
(`degrade`: `darknet_cfg.drop_heads` on the cfg, the kept layers' weights carried over) can
edit the cfg and rebuild. `forward` returns the raw head
tensors, (N, len(mask) * (5 + classes), H, W), one per [yolo] layer in cfg order; decoding
them is `yolo_decode`, Darknet's decode (not Ultralytics'). Its parameters and one image's
feature maps are counted from the cfg first (`darknet_cfg.model_size`), and a network above
`max_parameters` or `max_feature_map_elements` is refused before any layer is built.

Where Darknet's implementations disagree, this follows the one a trained model came from:
- batch norm eps is 1e-5, as in the cuDNN path where Darknet models are trained
  (`cudnnBatchNormalizationForwardTraining(..., .01, ..., .00001, ...)`); its CPU paths use
  1e-6 (`sqrt(var + 1e-6)` in AlexeyAB, `sqrt(var) + 1e-6` in pjreddie), a difference
  below float noise for any real variance;
- batch norm momentum is 0.01: Darknet keeps `rolling = .99 * rolling + .01 * batch`, and
  torch's running stats are `(1 - momentum) * running + momentum * batch` (both, like
  cuDNN, average the unbiased batch variance);
- maxpool windows start at -(padding // 2) and run off the far edge, what lies outside
  counting as -inf (Darknet's -FLT_MAX), so size=2/stride=1 pads bottom/right only and
  keeps the map size.

`.weights` I/O follows `load_weights_upto`/`save_weights_upto`: int32 major, minor,
revision; `seen` as int64 when major*10 + minor >= 2 (and both below 1000), else int32;
then per conv layer in order: biases (BN beta with BN), [scales, rolling mean, rolling
variance], weights in OIHW order, all little-endian float32. Like Darknet's `partial`, a
file may hold only the first layers (`layers=` when writing, `partial=True` when reading),
the start for transfer learning from a pre-trained backbone.
"""

from __future__ import annotations

import io
import stat
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from toolchain.artifacts import write_bytes
from toolchain.errors import UserError
from toolchain.models.darknet_cfg import (
    MAX_FEATURE_MAP_ELEMENTS, MAX_PARAMETERS, Section, YoloHead, check_model_size, conv_padding, input_size,
    layer_sections, layer_shapes, maxpool_geometry, parse_cfg, resolve_references, write_cfg, yolo_heads,
)

BN_EPS = 1e-5
BN_MOMENTUM = 0.01
LEAKY_SLOPE = 0.1


def activate(x: torch.Tensor, name: str) -> torch.Tensor:
    if name == "linear":
        return x
    if name == "leaky":
        return F.leaky_relu(x, LEAKY_SLOPE)
    if name == "relu":
        return F.relu(x)
    if name == "logistic":
        return torch.sigmoid(x)
    if name == "tanh":
        return torch.tanh(x)
    if name == "mish":
        return F.mish(x)
    if name == "swish":
        return x * torch.sigmoid(x)
    raise ValueError(f"unknown activation {name!r}")


class ConvLayer(nn.Module):
    """[convolutional]: conv, then batch norm (which replaces the conv bias), then activation."""

    def __init__(self, section: Section, in_channels: int):
        super().__init__()
        self.batch_normalize = bool(section.get_int("batch_normalize", 0))
        self.activation = section.get_str("activation", "logistic")
        filters = section.get_int("filters", 1)
        self.conv = nn.Conv2d(in_channels, filters, section.get_int("size", 1), section.get_int("stride", 1),
                              conv_padding(section), groups=section.get_int("groups", 1),
                              bias=not self.batch_normalize)
        self.bn = nn.BatchNorm2d(filters, eps=BN_EPS, momentum=BN_MOMENTUM) if self.batch_normalize else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(x)
        if self.bn is not None:
            x = self.bn(x)
        return activate(x, self.activation)

    def darknet_tensors(self) -> list[torch.Tensor]:
        """The tensors in `.weights` file order."""
        if self.bn is None:
            return [self.conv.bias, self.conv.weight]
        return [self.bn.bias, self.bn.weight, self.bn.running_mean, self.bn.running_var, self.conv.weight]


class MaxPoolLayer(nn.Module):
    def __init__(self, section: Section):
        super().__init__()
        self.size, self.stride, self.padding = maxpool_geometry(section)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # Darknet's windows start at -(padding // 2) and there are (w + padding - size) // stride
        # + 1 of them; what lies outside the input counts as -inf. Where max_pool2d's own
        # implicit -inf padding gives exactly those windows, use it, so an ONNX export is one
        # MaxPool (no Pad with -inf, which a quantized flow could not hold).
        size, stride, padding = self.size, self.stride, self.padding
        before = padding // 2
        if padding % 2 == 0 and before <= size // 2:
            return F.max_pool2d(x, size, stride, before)
        if stride == 2 and padding <= size - 1 and before <= size // 2:
            # One more -inf column after = ceil mode, for stride 2.
            return F.max_pool2d(x, size, stride, before, ceil_mode=True)
        if stride == 1 and before + 1 <= size // 2:
            # Pad one more on both sides, then drop the extra first window.
            return F.max_pool2d(x, size, stride, before + 1)[:, :, 1:, 1:]
        x = F.pad(x, [before, padding - before, before, padding - before], value=float("-inf"))
        return F.max_pool2d(x, size, stride)


class UpsampleLayer(nn.Module):
    def __init__(self, section: Section):
        super().__init__()
        self.stride = section.get_int("stride", 2)
        self.scale = section.get_float("scale", 1.0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x, scale_factor=self.stride, mode="nearest")
        return x if self.scale == 1.0 else x * self.scale


class RouteLayer(nn.Module):
    """[route]: channel concatenation of earlier outputs, optionally one channel group of each."""

    def __init__(self, section: Section, index: int):
        super().__init__()
        self.sources = resolve_references(section, index)
        self.groups = section.get_int("groups", 1)
        self.group_id = section.get_int("group_id", 0)

    def forward(self, outputs: list[torch.Tensor]) -> torch.Tensor:
        parts = [self._group(outputs[i]) for i in self.sources]
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=1)

    def _group(self, x: torch.Tensor) -> torch.Tensor:
        if self.groups == 1:
            return x
        width = x.shape[1] // self.groups
        return x[:, self.group_id * width:(self.group_id + 1) * width]


class ShortcutLayer(nn.Module):
    """[shortcut]: the previous output plus earlier outputs, then an activation."""

    def __init__(self, section: Section, index: int):
        super().__init__()
        self.sources = resolve_references(section, index)
        self.activation = section.get_str("activation", "linear")

    def forward(self, outputs: list[torch.Tensor]) -> torch.Tensor:
        x = outputs[-1]
        for i in self.sources:
            x = x + outputs[i]
        return activate(x, self.activation)


class YoloLayer(nn.Module):
    """[yolo]: passes its raw input through; the model collects it as a head."""

    def __init__(self, head: YoloHead):
        super().__init__()
        self.head = head

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x


class DarknetModel(nn.Module):
    """The network of a cfg; refused (`UserError`) before any layer is built when its parameters
    or one image's feature maps, counted from the cfg, are above `max_parameters` or
    `max_feature_map_elements` (the recipes' limits.model_parameters, limits.feature_map_elements)."""

    def __init__(self, sections: list[Section], max_parameters: int = MAX_PARAMETERS,
                 max_feature_map_elements: int = MAX_FEATURE_MAP_ELEMENTS):
        # Counted from the cfg text, before anything is allocated: a cfg is a user's file, and
        # filters=2000000000 or width=100000 would otherwise ask for hundreds of GB.
        check_model_size(sections, max_parameters, max_feature_map_elements)
        super().__init__()
        self.sections = list(sections)
        self.channels, self.net_height, self.net_width = input_size(sections)
        shapes = layer_shapes(sections)
        heads = iter(yolo_heads(sections))
        modules = []
        for index, section in enumerate(layer_sections(sections)):
            in_channels = shapes[index - 1][0] if index else self.channels
            modules.append(_build_layer(section, index, in_channels, heads))
        self.layers = nn.ModuleList(modules)
        self.yolo_heads = [m.head for m in modules if isinstance(m, YoloLayer)]

    @classmethod
    def from_cfg_text(cls, text: str, source: str = "<cfg>", **limits) -> "DarknetModel":
        return cls(parse_cfg(text, source), **limits)

    def cfg_text(self) -> str:
        return write_cfg(self.sections)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        outputs = self.layer_outputs(x)
        return [out for layer, out in zip(self.layers, outputs) if isinstance(layer, YoloLayer)]

    def layer_outputs(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Every layer's output, in Darknet's layer order (what forward's heads are taken from)."""
        outputs: list[torch.Tensor] = []
        for layer in self.layers:
            # x is always outputs[-1]; route and shortcut read any earlier output.
            x = layer(outputs) if isinstance(layer, (RouteLayer, ShortcutLayer)) else layer(x)
            outputs.append(x)
        return outputs

    def conv_layers(self) -> list[tuple[int, ConvLayer]]:
        return [(i, m) for i, m in enumerate(self.layers) if isinstance(m, ConvLayer)]


def _build_layer(section: Section, index: int, in_channels: int, heads) -> nn.Module:
    if section.type == "convolutional":
        return ConvLayer(section, in_channels)
    if section.type == "maxpool":
        return MaxPoolLayer(section)
    if section.type == "upsample":
        return UpsampleLayer(section)
    if section.type == "route":
        return RouteLayer(section, index)
    if section.type == "shortcut":
        return ShortcutLayer(section, index)
    if section.type == "yolo":
        return YoloLayer(next(heads))
    raise ValueError(f"no module for [{section.type}]")


# ---------------------------------------------------------------- decode

class YoloBoxes(NamedTuple):
    """Decoded head: boxes (N, A, H, W, 4) as normalised cx, cy, w, h; objectness (N, A, H, W);
    class_probs (N, A, H, W, classes). Darknet's score for a class is objectness * class_prob."""

    boxes: torch.Tensor
    objectness: torch.Tensor
    class_probs: torch.Tensor


def split_head(raw: torch.Tensor, head: YoloHead) -> torch.Tensor:
    """(N, A*(5+C), H, W) -> (N, A, H, W, 5+C): Darknet stores each anchor's entries as planes."""
    n, _, h, w = raw.shape
    return raw.view(n, len(head.mask), head.classes + 5, h, w).permute(0, 1, 3, 4, 2)


def yolo_decode(raw: torch.Tensor, head: YoloHead, net_w: int, net_h: int) -> YoloBoxes:
    """Darknet's get_yolo_box (`decode_boxes`) with objectness and class probabilities.

    Classes go through the logistic, not softmax, as in Darknet's yolo layer.
    """
    p = split_head(raw, head)
    return YoloBoxes(decode_boxes(p, head, net_w, net_h), torch.sigmoid(p[..., 4]), torch.sigmoid(p[..., 5:]))


def decode_boxes(p: torch.Tensor, head: YoloHead, net_w: int, net_h: int,
                 max_log_scale: float | None = None) -> torch.Tensor:
    """(N, A, H, W, 4) normalised cx, cy, w, h from a `split_head` output, as Darknet's get_yolo_box:
    x = (col + sigmoid(tx)) / W, w = anchor_w * exp(tw) / net_w.

    With scale_x_y = s, sigmoid(t) becomes s * sigmoid(t) - (s - 1) / 2 (AlexeyAB).
    `max_log_scale` clamps tw, th before exp (training: the gradient of an overflowed exp
    would be 0 * inf = nan); None leaves them as they are, as Darknet does.
    """
    h, w = p.shape[2], p.shape[3]
    s = head.scale_x_y
    xy = torch.sigmoid(p[..., 0:2]) * s - 0.5 * (s - 1)
    cols = torch.arange(w, dtype=p.dtype, device=p.device).view(1, 1, 1, w)
    rows = torch.arange(h, dtype=p.dtype, device=p.device).view(1, 1, h, 1)
    anchors = torch.tensor(head.anchors, dtype=p.dtype, device=p.device).view(1, -1, 1, 1, 2)
    cx = (cols + xy[..., 0]) / w
    cy = (rows + xy[..., 1]) / h
    log_wh = p[..., 2:4] if max_log_scale is None else p[..., 2:4].clamp(max=max_log_scale)
    wh = torch.exp(log_wh) * anchors / torch.tensor([net_w, net_h], dtype=p.dtype, device=p.device)
    return torch.stack([cx, cy, wh[..., 0], wh[..., 1]], dim=-1)


# ---------------------------------------------------------------- counting

def count_parameters(model: nn.Module) -> int:
    """Learnable parameters: conv weights plus conv biases or BN gamma/beta (not running stats)."""
    return sum(p.numel() for p in model.parameters())


# ---------------------------------------------------------------- .weights

class WeightsHeader(NamedTuple):
    major: int
    minor: int
    revision: int
    seen: int


def _seen_is_int64(major: int, minor: int) -> bool:
    return major * 10 + minor >= 2 and major < 1000 and minor < 1000


class LoadedWeights(NamedTuple):
    """What `read_darknet_weights` read: the file's header, and `layers`, the cutoff: every
    layer below it took its weights from the file (all of them for a full file)."""

    major: int
    minor: int
    revision: int
    seen: int
    layers: int


def read_darknet_weights(model: DarknetModel, path: Path, partial: bool = False) -> LoadedWeights:
    """Load a Darknet `.weights` file into `model`.

    By default the file must match the cfg exactly. With `partial=True` it may also hold only
    the first layers' weights, as Darknet's `partial` command writes them (yolov3-tiny.conv.15:
    layers 0..14), provided it ends exactly where a convolutional layer's weights end; the
    layers after the cutoff keep their values. Darknet reads on to the end of any file, so it
    would half-load a layer; here a file ending inside a layer is refused in both modes.
    The whole file is checked before any tensor is copied, so a bad file leaves the model as
    it was.
    """
    path = Path(path)
    layers = [(index, layer.darknet_tensors()) for index, layer in model.conv_layers()]
    data = _read_weights_file(path, 4 * sum(t.numel() for _, tensors in layers for t in tensors))
    header, offset = _read_header(data, path)
    count = _layers_in_file(data, offset, layers, path, partial)
    with torch.no_grad():
        for _, tensors in layers[:count]:
            for tensor in tensors:
                values = np.frombuffer(data, "<f4", tensor.numel(), offset=offset).reshape(tuple(tensor.shape))
                tensor.copy_(torch.from_numpy(values.copy()))
                offset += 4 * tensor.numel()
    cutoff = layers[count][0] if count < len(layers) else len(model.layers)
    return LoadedWeights(*header, cutoff)


def _read_weights_file(path: Path, value_bytes: int) -> bytes:
    """The file's bytes, after its size is held to its header and the cfg's `value_bytes`: a
    device (/dev/zero), a fifo or a huge file is refused before more than its header is read."""
    try:
        info = path.stat()
    except FileNotFoundError:
        raise UserError(f"{path}: weights file not found") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read the weights file ({exc.strerror})") from None
    if not stat.S_ISREG(info.st_mode):
        raise UserError(f"{path}: not a regular file; a Darknet .weights file is a plain file")
    with open(path, "rb") as f:
        _, offset = _read_header(f.read(20), path)
        need = offset + value_bytes
        if info.st_size > need:
            raise UserError(f"{path}: {info.st_size} bytes, but the cfg's convolutional layers need {need}; "
                            f"{info.st_size - need} bytes are left over at byte {need} (wrong cfg for these weights?)")
        f.seek(0)
        return f.read(need)


def _layers_in_file(data: bytes, offset: int, layers: list, path: Path, partial: bool) -> int:
    """How many of the conv `layers` the file holds in full; a `UserError` unless that is all of
    them (or, when `partial`, the file ends exactly after one of them)."""
    if partial:
        end = offset
        for count, (_, tensors) in enumerate(layers):
            if end == len(data):
                return count
            end += sum(4 * t.numel() for t in tensors)
    flat = [(index, t) for index, tensors in layers for t in tensors]
    hint = ("; a partial file must end where a layer's weights end (wrong cfg, or an incomplete file?)" if partial
            else " (wrong cfg, or an incomplete file?)")
    _check_length(data, offset, flat, path, hint)
    return len(layers)


def _read_header(data: bytes, path: Path) -> tuple[WeightsHeader, int]:
    if len(data) < 12:
        raise UserError(f"{path}: {len(data)} bytes is too short for a Darknet weights header (12 + 8 bytes)")
    major, minor, revision = (int(v) for v in np.frombuffer(data, "<i4", 3))
    seen_dtype, seen_bytes = ("<i8", 8) if _seen_is_int64(major, minor) else ("<i4", 4)
    if len(data) < 12 + seen_bytes:
        raise UserError(f"{path}: truncated in the header at byte {len(data)}; version {major}.{minor} "
                        f"needs {12 + seen_bytes} header bytes")
    seen = int(np.frombuffer(data, seen_dtype, 1, offset=12)[0])
    return WeightsHeader(major, minor, revision, seen), 12 + seen_bytes


def _check_length(data: bytes, offset: int, tensors: list[tuple[int, torch.Tensor]], path: Path, hint: str) -> None:
    for layer, tensor in tensors:
        end = offset + 4 * tensor.numel()
        if end > len(data):
            raise UserError(f"{path}: truncated at byte {len(data)}: convolutional layer {layer} needs bytes "
                            f"{offset}..{end} for {tensor.numel()} values{hint}")
        offset = end
    if len(data) > offset:
        raise UserError(f"{path}: {len(data)} bytes, but the cfg's convolutional layers need {offset}; "
                        f"{len(data) - offset} bytes are left over at byte {offset} (wrong cfg for these weights?)")


def darknet_weights_bytes(model: DarknetModel, seen: int = 0, layers: int | None = None) -> bytes:
    """The `.weights` file of `model`; with `layers=N`, of layers 0..N-1 only, as Darknet's
    `partial` (save_weights_upto) writes it."""
    cutoff = len(model.layers) if layers is None else layers
    if not 0 <= cutoff <= len(model.layers):
        raise UserError(f"cannot write the weights of the first {cutoff} layers: the network has "
                        f"{len(model.layers)}")
    chunks = [np.array([0, 2, 0], "<i4").tobytes(), np.array([seen], "<i8").tobytes()]
    for _, layer in (c for c in model.conv_layers() if c[0] < cutoff):
        for tensor in layer.darknet_tensors():
            chunks.append(tensor.detach().cpu().numpy().astype("<f4").tobytes())  # OIHW is C order
    return b"".join(chunks)


def write_darknet_weights(model: DarknetModel, path: Path, seen: int = 0, layers: int | None = None) -> None:
    """Write `model` (or, with `layers=N`, its layers 0..N-1) as a Darknet 0.2.0 `.weights`
    file, atomically; `read_darknet_weights(..., partial=True)` reads a partial one back."""
    write_bytes(Path(path), darknet_weights_bytes(model, seen, layers))


# ---------------------------------------------------------------- ONNX

def export_onnx(model: DarknetModel, path: Path, height: int | None = None, width: int | None = None,
                opset: int = 13) -> None:
    """The raw-head model as ONNX (input `images`, outputs `head0`, `head1`, ...), atomically."""
    height, width = height or model.net_height, width or model.net_width
    parameter = next(model.parameters(), None)
    device = parameter.device if parameter is not None else "cpu"
    example = torch.zeros(1, model.channels, height, width, device=device)
    names = [f"head{i}" for i in range(len(model.yolo_heads))]
    was_training = model.training
    model.eval()
    buffer = io.BytesIO()
    try:
        # The TorchScript exporter on purpose: the dynamo one needs onnxscript, which is not a
        # dependency, so its deprecation notice would only be noise for the user.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            torch.onnx.export(model, (example,), buffer, dynamo=False, opset_version=opset,
                              input_names=["images"], output_names=names)
    finally:
        model.train(was_training)
    write_bytes(Path(path), buffer.getvalue())
