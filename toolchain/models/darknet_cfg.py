"""Darknet `.cfg` text: parse, write back, edit, and the shape arithmetic Darknet does on it.

The cfg is the one architecture description the YOLO stages share: train builds a model
from it, prune and layer degradation edit it, quantize and export read it. Edits are pure
functions returning a new section list; the model is then rebuilt from the edited cfg.

Conventions follow Darknet (AlexeyAB/darknet `parser.c`, which pjreddie's agrees with for
the layers supported here):
- a line is stripped of *all* whitespace before it is read (`mask = 3, 4` is `mask=3,4`);
  lines starting with `#` or `;` are comments;
- layer index 0 is the first section after `[net]`; `route`/`shortcut` indices below 0 are
  relative to the layer that holds them (`-1` is the layer just before);
- defaults are Darknet's: a conv's activation defaults to `logistic`, a maxpool's `size`
  to its `stride` and its `padding` to `size - 1`.

Unlike Darknet, which warns and carries on, anything this toolchain cannot reproduce
exactly is a `UserError` naming `file:line`: an unknown section or option of a layer
section (Darknet would apply it, we would silently not), a bad number (a size, stride or
count below 1, a padding below 0), a reference outside the network. `[net]` and `[yolo]`
accept any other option, since those are training knobs that do not change the forward
pass (except `new_coords`, which is refused).

`model_size` counts a network's parameters and per-image feature-map values from the cfg
alone, so that `check_model_size` refuses `filters=2000000000` or `width=100000` against the
limits before anything is allocated.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from toolchain.errors import UserError
from toolchain.messages import quote

ACTIVATIONS = ("leaky", "linear", "relu", "logistic", "tanh", "mish", "swish")
SECTION_ALIASES = {"network": "net", "conv": "convolutional", "max": "maxpool"}

INT, FLOAT, INTS, FLOATS, ACTIVATION = "int", "float", "ints", "floats", "activation"
# Options each section type understands, with their kinds. For the layer types in
# STRICT_TYPES any other option is refused.
OPTION_KINDS = {
    "net": {"width": INT, "height": INT, "channels": INT},
    "convolutional": {"filters": INT, "size": INT, "stride": INT, "pad": INT, "padding": INT,
                      "groups": INT, "batch_normalize": INT, "activation": ACTIVATION},
    "maxpool": {"size": INT, "stride": INT, "padding": INT},
    "route": {"layers": INTS, "groups": INT, "group_id": INT},
    "upsample": {"stride": INT, "scale": FLOAT},
    "shortcut": {"from": INTS, "activation": ACTIVATION},
    "yolo": {"mask": INTS, "anchors": FLOATS, "classes": INT, "num": INT, "jitter": FLOAT,
             "ignore_thresh": FLOAT, "truth_thresh": FLOAT, "random": FLOAT, "scale_x_y": FLOAT,
             "new_coords": INT, "max": INT},
}
STRICT_TYPES = ("convolutional", "maxpool", "route", "upsample", "shortcut")
REQUIRED = {"route": ("layers",), "shortcut": ("from",)}


@dataclass
class Section:
    """One `[type]` block: its options as strings, in file order, and where it came from."""

    type: str
    options: dict[str, str]
    line: int = field(default=0, compare=False)
    source: str = field(default="<cfg>", compare=False)
    option_lines: dict[str, int] = field(default_factory=dict, compare=False, repr=False)

    def where(self, key: str | None = None) -> str:
        return f"{self.source}:{self.option_lines.get(key, self.line)}"

    def with_options(self, **changes) -> "Section":
        """A copy with some options set (values are written as Darknet text)."""
        options = dict(self.options)
        options.update({k: _as_text(v) for k, v in changes.items()})
        return dataclasses.replace(self, options=options, option_lines=dict(self.option_lines))

    def get_str(self, key: str, default: str | None = None) -> str | None:
        return self.options.get(key, default)

    def get_int(self, key: str, default: int | None = None) -> int | None:
        return self._get(key, default, _parse_int)

    def get_float(self, key: str, default: float | None = None) -> float | None:
        return self._get(key, default, _parse_float)

    def get_ints(self, key: str, default: list[int] | None = None) -> list[int] | None:
        return self._get(key, default, lambda text: [_parse_int(t) for t in text.split(",")])

    def get_floats(self, key: str, default: list[float] | None = None) -> list[float] | None:
        return self._get(key, default, lambda text: [_parse_float(t) for t in text.split(",")])

    def _get(self, key, default, parse):
        if key not in self.options:
            return default
        try:
            return parse(self.options[key])
        except ValueError:
            raise UserError(f"{self.where(key)}: [{self.type}] {key}={self.options[key]} is not "
                            f"a valid {_describe(parse)}") from None


def _parse_int(text: str) -> int:
    return int(text, 10)


def _parse_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(text)
    return value


def _describe(parse) -> str:
    return {_parse_int: "whole number", _parse_float: "number"}.get(parse, "comma-separated list of numbers")


def _as_text(value) -> str:
    if isinstance(value, (list, tuple)):
        return ",".join(_as_text(v) for v in value)
    if isinstance(value, float) and value.is_integer():
        return str(int(value)) if abs(value) < 1e15 else repr(value)
    return str(value)


# ---------------------------------------------------------------- text in and out

def parse_cfg(text: str, source: str = "<cfg>") -> list[Section]:
    """Sections of a Darknet cfg, `[net]` first, each checked as Darknet would read it."""
    sections: list[Section] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = "".join(raw.split())
        if not line or line[0] in "#;":
            continue
        if line.startswith("["):
            sections.append(_section_header(line, number, source))
        elif not sections:
            raise UserError(f"{source}:{number}: option {quote(line)} comes before any [section]")
        else:
            _add_option(sections[-1], line, number)
    _check_structure(sections, source)
    return sections


def read_cfg(path: Path) -> list[Section]:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserError(f"{path}: cfg file not found") from None
    except UnicodeDecodeError:
        raise UserError(f"{path}: not a text file (a Darknet cfg is UTF-8/ASCII text)") from None
    return parse_cfg(text, source=str(path))


def write_cfg(sections: list[Section]) -> str:
    """Darknet cfg text for the sections: `parse_cfg(write_cfg(s)) == s`."""
    blocks = []
    for section in sections:
        lines = [f"[{section.type}]"] + [f"{key}={value}" for key, value in section.options.items()]
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks) + "\n"


def _section_header(line: str, number: int, source: str) -> Section:
    if not line.endswith("]"):
        raise UserError(f"{source}:{number}: section header {quote(line)} has no closing ']'")
    kind = line[1:-1]
    kind = SECTION_ALIASES.get(kind, kind)
    if kind not in OPTION_KINDS:
        known = ", ".join(f"[{k}]" for k in OPTION_KINDS)
        raise UserError(f"{source}:{number}: unknown or unsupported section {quote('[' + kind + ']')}; this "
                        f"toolchain reads {known}")
    return Section(kind, {}, line=number, source=source)


def _add_option(section: Section, line: str, number: int) -> None:
    key, equals, value = line.partition("=")
    if not equals or not key:
        raise UserError(f"{section.source}:{number}: {quote(line)} is not a key=value option")
    if key in section.options:
        raise UserError(f"{section.source}:{number}: [{section.type}] sets {key} twice "
                        f"(first at line {section.option_lines[key]})")
    section.options[key] = value
    section.option_lines[key] = number


def _check_structure(sections: list[Section], source: str) -> None:
    if not sections or sections[0].type != "net":
        raise UserError(f"{source}:{sections[0].line if sections else 1}: a Darknet cfg starts with a [net] section")
    _check_positive(sections[0], "width", "height", "channels")
    for index, section in enumerate(sections):
        if index and section.type == "net":
            raise UserError(f"{section.where()}: a second [net] section; only the first may be [net]")
        _check_options(section)
        if index:
            _check_layer(section, index - 1)


def _check_options(section: Section) -> None:
    kinds = OPTION_KINDS[section.type]
    for key in section.options:
        kind = kinds.get(key)
        if kind is None:
            if section.type in STRICT_TYPES:
                raise UserError(f"{section.where(key)}: [{section.type}] option {key} is not supported "
                                f"(understood: {', '.join(kinds)})")
            continue
        if kind == ACTIVATION:
            if section.options[key] not in ACTIVATIONS:
                raise UserError(f"{section.where(key)}: activation={section.options[key]} is not one of "
                                f"{', '.join(ACTIVATIONS)}")
        else:
            getter = {INT: section.get_int, FLOAT: section.get_float, INTS: section.get_ints, FLOATS: section.get_floats}
            getter[kind](key)
    for key in REQUIRED.get(section.type, ()):
        if key not in section.options:
            raise UserError(f"{section.where()}: [{section.type}] needs {key}=")


def _check_layer(section: Section, index: int) -> None:
    if section.type == "convolutional":
        _check_positive(section, "filters", "size", "stride", "groups")
        _check_positive(section, "pad", "padding", low=0)
        _check_choice(section, "batch_normalize", (0, 1))
    elif section.type == "maxpool":
        _check_positive(section, "size", "stride")
        _check_positive(section, "padding", low=0)
    elif section.type == "upsample":
        _check_positive(section, "stride")
    elif section.type == "route":
        _check_positive(section, "groups")
        group_id = section.get_int("group_id", 0)
        if not 0 <= group_id < section.get_int("groups", 1):
            raise UserError(f"{section.where('group_id')}: group_id={group_id} is not below groups={section.get_int('groups', 1)}")
    elif section.type == "yolo":
        _check_yolo(section)
    for key in ("layers", "from"):
        if section.type in ("route", "shortcut") and key in section.options:
            resolve_references(section, index, key)


def _check_positive(section: Section, *keys: str, low: int = 1) -> None:
    for key in keys:
        value = section.get_int(key, low)
        if value < low:
            raise UserError(f"{section.where(key)}: [{section.type}] {key}={value} must be at least {low}")


def _check_choice(section: Section, key: str, choices: tuple) -> None:
    value = section.get_int(key, choices[0])
    if value not in choices:
        raise UserError(f"{section.where(key)}: [{section.type}] {key}={value} must be one of {choices}")


def _check_yolo(section: Section) -> None:
    num = section.get_int("num", 1)
    classes = section.get_int("classes", 20)
    if num < 1 or classes < 1:
        raise UserError(f"{section.where()}: [yolo] needs num >= 1 and classes >= 1 (got num={num}, classes={classes})")
    anchors = section.get_floats("anchors")
    if anchors is None or len(anchors) != 2 * num:
        count = "none" if anchors is None else len(anchors)
        raise UserError(f"{section.where('anchors')}: [yolo] num={num} needs {2 * num} anchor values (w,h pairs), got {count}")
    for m in section.get_ints("mask", list(range(num))):
        if not 0 <= m < num:
            raise UserError(f"{section.where('mask')}: [yolo] mask value {m} is not an anchor index 0..{num - 1}")
    if section.get_int("new_coords", 0) != 0:
        raise UserError(f"{section.where('new_coords')}: [yolo] new_coords=1 (the scaled-YOLOv4 decode) is not supported")


def resolve_references(section: Section, index: int, key: str | None = None) -> list[int]:
    """Absolute layer indices a route (`layers=`) or shortcut (`from=`) at `index` reads."""
    key = key or ("layers" if section.type == "route" else "from")
    resolved = []
    for ref in section.get_ints(key):
        target = index + ref if ref < 0 else ref
        if not 0 <= target < index:
            raise UserError(f"{section.where(key)}: [{section.type}] {key} value {ref} points to layer {target}, "
                            f"outside layers 0..{index - 1} before this one (layer {index})")
        resolved.append(target)
    return resolved


# ---------------------------------------------------------------- reading the network

def layer_sections(sections: list[Section]) -> list[Section]:
    """The layers, indexed as Darknet indexes them (0 = first section after [net])."""
    return sections[1:]


@dataclass(frozen=True)
class YoloHead:
    """What a `[yolo]` layer says about decoding and training its head."""

    layer: int
    mask: tuple[int, ...]
    anchors: tuple[tuple[float, float], ...]   # the masked anchors, in pixels of the net input
    all_anchors: tuple[tuple[float, float], ...]
    classes: int
    num: int
    ignore_thresh: float
    scale_x_y: float

    @property
    def channels(self) -> int:
        return len(self.mask) * (self.classes + 5)


def yolo_heads(sections: list[Section]) -> list[YoloHead]:
    """One `YoloHead` per `[yolo]` layer, in cfg order."""
    heads = []
    for index, section in enumerate(layer_sections(sections)):
        if section.type == "yolo":
            heads.append(_yolo_head(section, index))
    return heads


def _yolo_head(section: Section, index: int) -> YoloHead:
    num = section.get_int("num", 1)
    values = section.get_floats("anchors")
    pairs = tuple((values[2 * i], values[2 * i + 1]) for i in range(num))
    mask = tuple(section.get_ints("mask", list(range(num))))
    return YoloHead(
        layer=index, mask=mask, anchors=tuple(pairs[m] for m in mask), all_anchors=pairs,
        classes=section.get_int("classes", 20), num=num,
        ignore_thresh=section.get_float("ignore_thresh", 0.5), scale_x_y=section.get_float("scale_x_y", 1.0))


def input_size(sections: list[Section]) -> tuple[int, int, int]:
    """(channels, height, width) of the network input, from [net]."""
    net = sections[0]
    shape = net.get_int("channels", 3), net.get_int("height", 416), net.get_int("width", 416)
    if min(shape) < 1:
        key = ("channels", "height", "width")[shape.index(min(shape))]
        raise UserError(f"{net.where(key)}: [net] channels, height and width must be at least 1, got {shape}")
    return shape


def conv_padding(section: Section) -> int:
    # Darknet: pad=1 overrides padding= with size/2.
    if section.get_int("pad", 0):
        return section.get_int("size", 1) // 2
    return section.get_int("padding", 0)


def maxpool_geometry(section: Section) -> tuple[int, int, int]:
    """(size, stride, padding) with Darknet's defaults: size = stride, padding = size - 1."""
    stride = section.get_int("stride", 1)
    size = section.get_int("size", stride)
    return size, stride, section.get_int("padding", size - 1)


def maxpool_output(length: int, size: int, stride: int, padding: int) -> int:
    """make_maxpool_layer's out = (w + padding - size) / stride + 1 (for w + padding >= size)."""
    return (length + padding - size) // stride + 1


def layer_shapes(sections: list[Section], height: int | None = None, width: int | None = None) -> list[tuple[int, int, int]]:
    """(channels, height, width) each layer outputs for an input of the given (or [net]) size."""
    channels, net_h, net_w = input_size(sections)
    previous = (channels, height or net_h, width or net_w)
    shapes: list[tuple[int, int, int]] = []
    for index, section in enumerate(layer_sections(sections)):
        previous = _layer_shape(section, index, previous, shapes)
        if min(previous) < 1:
            raise UserError(f"{section.where()}: [{section.type}] (layer {index}) would output an empty "
                            f"{previous[1]}x{previous[2]}x{previous[0]} map; the input is too small")
        shapes.append(previous)
    return shapes


def _layer_shape(section: Section, index: int, shape: tuple[int, int, int], shapes: list) -> tuple[int, int, int]:
    c, h, w = shape
    if section.type == "convolutional":
        return _conv_shape(section, index, shape)
    if section.type == "maxpool":
        size, stride, padding = maxpool_geometry(section)
        if min(h, w) + padding < size:
            raise UserError(f"{section.where()}: [maxpool] (layer {index}) window {size} is larger than its "
                            f"{w}x{h} input plus padding {padding}; the input is too small")
        return c, maxpool_output(h, size, stride, padding), maxpool_output(w, size, stride, padding)
    if section.type == "upsample":
        stride = section.get_int("stride", 2)
        return c, h * stride, w * stride
    if section.type == "route":
        return _route_shape(section, index, shapes)
    if section.type == "shortcut":
        return _shortcut_shape(section, index, shape, shapes)
    if section.type == "yolo":
        expected = _yolo_head(section, index).channels
        if c != expected:
            raise UserError(f"{section.where()}: [yolo] (layer {index}) expects {expected} channels "
                            f"(len(mask) * (classes + 5)) but the layer before gives {c}; set filters={expected}")
    return shape


def _conv_shape(section: Section, index: int, shape: tuple[int, int, int]) -> tuple[int, int, int]:
    c, h, w = shape
    groups = section.get_int("groups", 1)
    filters = section.get_int("filters", 1)
    if c % groups or filters % groups:
        raise UserError(f"{section.where('groups')}: [convolutional] (layer {index}) groups={groups} does not divide "
                        f"its {c} input channels and {filters} filters")
    size, stride, padding = section.get_int("size", 1), section.get_int("stride", 1), conv_padding(section)
    out_h = (h + 2 * padding - size) // stride + 1
    out_w = (w + 2 * padding - size) // stride + 1
    return filters, out_h, out_w


def _route_shape(section: Section, index: int, shapes: list) -> tuple[int, int, int]:
    sources = [shapes[i] for i in resolve_references(section, index)]
    if any(s[1:] != sources[0][1:] for s in sources):
        sizes = ", ".join(f"{s[2]}x{s[1]}" for s in sources)
        raise UserError(f"{section.where('layers')}: [route] (layer {index}) joins maps of different sizes: {sizes}")
    groups = section.get_int("groups", 1)
    if any(s[0] % groups for s in sources):
        raise UserError(f"{section.where('groups')}: [route] (layer {index}) groups={groups} does not divide "
                        f"the channels of every input")
    return sum(s[0] for s in sources) // groups, sources[0][1], sources[0][2]


def _shortcut_shape(section: Section, index: int, shape: tuple[int, int, int], shapes: list) -> tuple[int, int, int]:
    for target in resolve_references(section, index):
        if shapes[target] != shape:
            raise UserError(f"{section.where('from')}: [shortcut] (layer {index}) adds layer {target}'s "
                            f"{shapes[target]} to {shape}; only equal shapes are supported")
    return shape


def darknet_bflops(sections: list[Section], height: int | None = None, width: int | None = None) -> float:
    """Darknet's BFLOPs: sum over conv layers of 2 * weights * out_h * out_w / 1e9."""
    shapes = layer_shapes(sections, height, width)
    channels = input_size(sections)[0]
    total = 0.0
    for index, section in enumerate(layer_sections(sections)):
        in_channels = shapes[index - 1][0] if index else channels
        if section.type == "convolutional":
            weights = conv_weight_count(section, in_channels)
            total += 2.0 * weights * shapes[index][1] * shapes[index][2]
    return total / 1e9


def conv_weight_count(section: Section, in_channels: int) -> int:
    size = section.get_int("size", 1)
    return section.get_int("filters", 1) * (in_channels // section.get_int("groups", 1)) * size * size


# ---------------------------------------------------------------- size before allocation

# Largest network built by default (the recipes' limits set their own): Darknet's stock
# yolov3-tiny has 8,852,366 parameters and, at 608 x 608, 17,509,222 feature-map values per
# image; these allow some 23 and 29 times that (about 0.8 GB of weights, 2 GB of maps).
MAX_PARAMETERS = 200_000_000
MAX_FEATURE_MAP_ELEMENTS = 500_000_000


class ModelSize(NamedTuple):
    """What a cfg's network holds, counted from the cfg alone (no tensor is made)."""

    parameters: int                # learnable values: conv weights, plus conv biases or BN gamma and beta
    feature_map_elements: int      # values the layers output for one image, summed over the layers
    largest_feature_map: int       # values of the largest single layer output
    layer_parameters: tuple        # per layer, for naming the one that is too large
    layer_elements: tuple


def model_size(sections: list[Section], height: int | None = None, width: int | None = None) -> ModelSize:
    """Parameters and per-image feature-map values of the network, for the given (or [net]) input size.

    The parameters are what `darknet.count_parameters` counts on the built model (BN running
    statistics are buffers, not parameters); the shapes are `layer_shapes`'.
    """
    shapes = layer_shapes(sections, height, width)
    channels = input_size(sections)[0]
    parameters, elements = [], []
    for index, section in enumerate(layer_sections(sections)):
        count = 0
        if section.type == "convolutional":
            in_channels = shapes[index - 1][0] if index else channels
            count = conv_weight_count(section, in_channels) + section.get_int("filters", 1) * (
                2 if section.get_int("batch_normalize", 0) else 1)
        parameters.append(count)
        elements.append(math.prod(shapes[index]))
    return ModelSize(sum(parameters), sum(elements), max(elements, default=0), tuple(parameters), tuple(elements))


def check_model_size(sections: list[Section], max_parameters: int, max_feature_map_elements: int) -> ModelSize:
    """`model_size`, or a `UserError` when either count is above its limit.

    The error names the layer at which the count, summed in cfg order, passes the limit: the
    first absurd value (filters=2000000000) is where it explodes.
    """
    size = model_size(sections)
    layers = layer_sections(sections)
    if size.parameters > max_parameters:
        index = _passes(size.layer_parameters, max_parameters)
        section = layers[index]
        shapes = layer_shapes(sections)
        in_channels = shapes[index - 1][0] if index else input_size(sections)[0]
        raise UserError(f"{section.where('filters')}: [{section.type}] (layer {index}) filters="
                        f"{section.get_int('filters', 1)} size={section.get_int('size', 1)} on {in_channels} "
                        f"channels: {size.parameters} parameters is more than limits.model_parameters "
                        f"({max_parameters})")
    if size.feature_map_elements > max_feature_map_elements:
        index = _passes(size.layer_elements, max_feature_map_elements)
        section, (channels, height, width) = layers[index], layer_shapes(sections)[index]
        _, net_h, net_w = input_size(sections)
        raise UserError(f"{section.where()}: [{section.type}] (layer {index}) outputs {channels} x {height} x "
                        f"{width} for the {net_w} x {net_h} input of [net] ({sections[0].where('width')}): "
                        f"{size.feature_map_elements} feature-map elements per image is more than "
                        f"limits.feature_map_elements ({max_feature_map_elements})")
    return size


def _passes(counts: tuple, limit: int) -> int:
    """Index of the layer at which the running sum of `counts` first exceeds `limit`."""
    total = 0
    for index, count in enumerate(counts):
        total += count
        if total > limit:
            return index
    return len(counts) - 1


# ---------------------------------------------------------------- edits (pure)

def set_classes(sections: list[Section], classes: int) -> list[Section]:
    """Every [yolo] gets `classes`; the conv feeding it gets filters = len(mask) * (classes + 5)."""
    if classes < 1:
        raise UserError(f"class count must be at least 1, got {classes}")
    edited = list(sections)
    for head in yolo_heads(sections):
        position = head.layer + 1
        feeder = edited[position - 1]
        if feeder.type != "convolutional":
            raise UserError(f"{sections[position].where()}: [yolo] (layer {head.layer}) must follow a "
                            f"[convolutional] layer to set its class count, not [{feeder.type}]")
        edited[position] = edited[position].with_options(classes=classes)
        edited[position - 1] = feeder.with_options(filters=len(head.mask) * (classes + 5))
    return edited


def set_anchors(sections: list[Section], values: list[float]) -> list[Section]:
    """Every [yolo] gets these anchors, a flat w, h list (num = its pairs); masks must still fit."""
    count = len(values) // 2
    edited = list(sections)
    for head in yolo_heads(sections):
        if max(head.mask) >= count:
            raise UserError(f"{sections[head.layer + 1].where('mask')}: [yolo] mask {list(head.mask)} needs more "
                            f"than the {count} anchors computed")
        edited[head.layer + 1] = edited[head.layer + 1].with_options(anchors=values, num=count)
    return edited


def set_input_size(sections: list[Section], width: int, height: int) -> list[Section]:
    if width < 1 or height < 1:
        raise UserError(f"input width and height must be at least 1, got {width}x{height}")
    return [sections[0].with_options(width=width, height=height)] + list(sections[1:])


def scaled_filters(filters: int, multiplier: float) -> int:
    """filters * multiplier rounded half up to a multiple of 8, and never below 8.

    Multiples of 8 keep channel counts friendly to hardware lanes and to vectorised
    kernels; the floor of 8 keeps a narrow layer from vanishing.
    """
    return max(8, 8 * math.floor(filters * multiplier / 8 + 0.5))


def scale_width(sections: list[Section], multiplier: float) -> list[Section]:
    """Conv filters scaled by `multiplier` (see `scaled_filters`), except convs feeding a [yolo]."""
    if multiplier <= 0:
        raise UserError(f"width multiplier must be positive, got {multiplier}")
    heads = {h.layer for h in yolo_heads(sections)}
    edited = [sections[0]]
    for index, section in enumerate(layer_sections(sections)):
        if section.type == "convolutional" and index + 1 not in heads:
            section = section.with_options(filters=scaled_filters(section.get_int("filters", 1), multiplier))
        edited.append(section)
    return edited


def remove_layers(sections: list[Section], indices) -> list[Section]:
    """The cfg without the given layers, route/shortcut references renumbered.

    Relative references stay relative and absolute ones absolute. A kept route/shortcut
    that reads a removed layer is an error. Layers that simply read their predecessor now
    read the previous kept layer; `layer_shapes` (run when the model is built) checks that
    this still fits.
    """
    layers = layer_sections(sections)
    removed = set(indices)
    outside = sorted(i for i in removed if not 0 <= i < len(layers))
    if outside:
        raise UserError(f"cannot remove layers {outside}: the network has layers 0..{len(layers) - 1}")
    new_index, kept = {}, [sections[0]]
    for old, section in enumerate(layers):
        if old in removed:
            continue
        new_index[old] = len(kept) - 1
        kept.append(_renumbered(section, old, new_index, removed))
    return kept


def _renumbered(section: Section, old: int, new_index: dict[int, int], removed: set[int]) -> Section:
    if section.type not in ("route", "shortcut"):
        return section
    key = "layers" if section.type == "route" else "from"
    refs = []
    for ref, target in zip(section.get_ints(key), resolve_references(section, old, key)):
        if target in removed:
            raise UserError(f"{section.where(key)}: [{section.type}] (layer {old}) reads layer {target}, "
                            f"which is being removed; remove layer {old} too or keep layer {target}")
        refs.append(new_index[target] - new_index[old] if ref < 0 else new_index[target])
    return section.with_options(**{key: refs})


def layer_inputs(section: Section, index: int) -> list[int]:
    """The layers whose outputs layer `index` reads (-1 is the network input).

    A route reads only its `layers=`; every other layer reads the one before it (a shortcut
    also its `from=`), as in Darknet, where each layer's input is the previous output.
    """
    if section.type == "route":
        return resolve_references(section, index)
    if section.type == "shortcut":
        return [index - 1] + resolve_references(section, index)
    return [index - 1]


def layer_readers(sections: list[Section]) -> list[list[int]]:
    """For each layer, the layers that read its output (`layer_inputs` turned around)."""
    layers = layer_sections(sections)
    readers: list[list[int]] = [[] for _ in layers]
    for index, section in enumerate(layers):
        for target in layer_inputs(section, index):
            if target >= 0:
                readers[target].append(index)
    return readers


def head_branch(sections: list[Section], heads) -> list[int]:
    """The layers `drop_heads` removes: the named heads and every layer whose output feeds
    only removed layers, sorted.

    `heads` are head positions, 0..k-1 for the k [yolo] layers in cfg order (the order of
    `yolo_heads` and of the model's outputs; in YOLOv3-tiny 0 is the 13x13 head, 1 the 26x26).
    Dropping every head, a position that is not a head, or a head another kept layer reads
    is a `UserError`.
    """
    head_layers = [h.layer for h in yolo_heads(sections)]
    positions = sorted(set(heads))
    outside = [p for p in positions if not 0 <= p < len(head_layers)]
    if outside:
        raise UserError(f"cannot drop heads {outside}: the network has heads 0..{len(head_layers) - 1} "
                        f"([yolo] layers {head_layers}, in cfg order)")
    if len(positions) == len(head_layers):
        raise UserError(f"cannot drop all {len(head_layers)} heads ([yolo] layers {head_layers}): "
                        f"a detector needs at least one")
    readers = layer_readers(sections)
    removed = {head_layers[p] for p in positions}
    kept_heads = set(head_layers) - removed
    # Readers come after what they read, so one backward pass settles every layer.
    for index in range(len(readers) - 1, -1, -1):
        if index not in kept_heads and readers[index] and all(r in removed for r in readers[index]):
            removed.add(index)
    for layer in sorted(removed):
        kept = [r for r in readers[layer] if r not in removed]
        if kept:
            raise UserError(f"{sections[layer + 1].where()}: cannot drop the [yolo] head at layer {layer}: "
                            f"layer {kept[0]}, which stays, reads its output")
    return sorted(removed)


def drop_heads(sections: list[Section], heads) -> list[Section]:
    """Layer degradation: the cfg without the given heads (positions, see `head_branch`) and
    their branches, references renumbered (`remove_layers`).

    In YOLOv3-tiny dropping head 1 (26x26) removes layers 17..23, dropping head 0 (13x13)
    removes layers 14..16.
    """
    return remove_layers(sections, head_branch(sections, heads))
