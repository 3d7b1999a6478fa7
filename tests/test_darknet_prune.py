"""BN channel pruning: the folded scale and shift, the selection rules and guards, the smaller
model's channel bookkeeping through maxpool / upsample / route, the constant a removed channel
leaves behind, the border it cannot reach, and files that OpenCV's Darknet importer and the
toolchain's own .weights reader accept."""

import copy
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from toolchain.errors import UserError
from toolchain.models.darknet import (
    BN_EPS, DarknetModel, count_parameters, read_darknet_weights, write_darknet_weights,
)
from toolchain.models.darknet_cfg import (
    model_size, parse_cfg, read_cfg, set_classes, set_input_size, yolo_heads,
)
from toolchain.compress.bn_prune import border_effect, bn_scale_shift, prune, prune_channels, select_channels
from conftest import randomised

STOCK = Path(__file__).resolve().parents[1] / "recipes/cfg/yolov3-tiny.cfg"

NET = "[net]\nwidth=16\nheight=16\nchannels=3\n"
HEAD = "[yolo]\nmask=0,1,2\nanchors=4,6,10,12,20,30\nclasses=1\nnum=3\n"


def conv(filters, size=1, bn=True, activation="leaky"):
    return (f"[convolutional]\n{'batch_normalize=1' if bn else ''}\nfilters={filters}\nsize={size}\nstride=1\n"
            f"pad=1\nactivation={activation}\n")


def head_conv(bn=False):
    return conv(18, 1, bn=bn, activation="linear")


def build(*blocks):
    return randomised(parse_cfg("\n".join((NET,) + blocks)))


# conv0 3x3 -> conv1 1x1 -> head conv 1x1: every consumer of a prunable layer is 1x1
ONE_BY_ONE = (conv(16, 3), conv(16, 1), head_conv(), HEAD)
# conv0 3x3 -> conv1 3x3 -> maxpool -> head conv 1x1: conv1 pads a pruned input
THREE_BY_THREE = (conv(16, 3), conv(16, 3), "[maxpool]\nsize=2\nstride=2\n", head_conv(), HEAD)




def set_bn(model, layer, channels=slice(None), **values):
    """Set gamma / beta / mean / var of some channels of a layer's batch norm."""
    bn = model.layers[layer].bn
    names = {"gamma": bn.weight, "beta": bn.bias, "mean": bn.running_mean, "var": bn.running_var}
    with torch.no_grad():
        for name, value in values.items():
            names[name][channels] = torch.as_tensor(value, dtype=torch.float32)


def mask(size, removed):
    keep = np.ones(size, bool)
    keep[list(removed)] = False
    return keep


def outputs(model, images):
    with torch.no_grad():
        return [t.detach().double().numpy() for t in model(torch.as_tensor(images))]


def images(model, count=2, seed=0):
    return np.random.default_rng(seed).uniform(0, 1, (count, 3, model.net_height, model.net_width)).astype(np.float32)


def leaky(x):
    return np.where(x > 0, x, 0.1 * x)


def stock(size=96):
    return set_classes(set_input_size(read_cfg(STOCK), size, size), 1)


def zero_gamma(model, removed, rng):
    """gamma = 0 on the removed channels (a = 0, so they output leaky(beta) exactly), beta of both signs."""
    for layer, channels in removed.items():
        beta = rng.uniform(0.2, 0.8, len(channels)) * rng.choice([-1, 1], len(channels))
        set_bn(model, layer, channels, gamma=0.0, beta=beta)


# ---------------------------------------------------------------- a and b

def test_bn_scale_shift_by_hand():
    model = build(conv(2, 3), head_conv(), HEAD)
    set_bn(model, 0, gamma=[2.0, -1.5], beta=[0.5, 0.25], mean=[1.0, -2.0], var=[4.0 - BN_EPS, 0.25 - BN_EPS])
    folded = bn_scale_shift(model)
    assert set(folded) == {0}  # the head conv has no batch norm
    a, b = folded[0]
    # a = gamma / sqrt(var + eps) = 2 / 2, -1.5 / 0.5; b = beta - mean * a = 0.5 - 1, 0.25 - (-2)(-3)
    np.testing.assert_allclose(a, [1.0, -3.0], rtol=1e-6)
    np.testing.assert_allclose(b, [-0.5, -5.75], rtol=1e-6)


# ---------------------------------------------------------------- the constant a removed channel leaves

def test_zero_gamma_channels_prune_exactly_through_1x1_consumers():
    model = build(*ONE_BY_ONE)
    rng = np.random.default_rng(1)
    removed = {0: [1, 4, 5, 9], 1: [0, 3, 7, 8, 12]}
    zero_gamma(model, removed, rng)
    pruned = prune_channels(model, {i: mask(16, r) for i, r in removed.items()})
    assert [s.get_int("filters") for s in pruned.sections[1:4]] == [12, 11, 18]
    x = images(model)
    np.testing.assert_allclose(outputs(pruned, x)[0], outputs(model, x)[0], atol=2e-5)
    # The fold: conv1 (BN) got its running mean lowered, the head conv (no BN) its bias raised, by
    # leaky(beta_c) * sum of the kernel over the removed inputs c; large enough that leaving it out fails.
    beta0 = model.layers[0].bn.bias.detach().double().numpy()[removed[0]]
    w1 = model.layers[1].conv.weight.detach().double().numpy()[:, removed[0]].sum(axis=(2, 3))
    shift1 = (w1 * leaky(beta0)).sum(axis=1)
    kept1 = np.flatnonzero(mask(16, removed[1]))
    np.testing.assert_allclose(pruned.layers[1].bn.running_mean.numpy(),
                               model.layers[1].bn.running_mean.numpy()[kept1] - shift1[kept1], atol=1e-6)
    beta1 = model.layers[1].bn.bias.detach().double().numpy()[removed[1]]
    w2 = model.layers[2].conv.weight.detach().double().numpy()[:, removed[1]].sum(axis=(2, 3))
    np.testing.assert_allclose(pruned.layers[2].conv.bias.detach().numpy(),
                               model.layers[2].conv.bias.detach().numpy() + (w2 * leaky(beta1)).sum(axis=1), atol=1e-6)
    assert np.abs(shift1).max() > 0.05
    effect = border_effect(model, pruned, x)
    assert effect["heads"][0]["border_cells"] == 0  # 1x1 convs pad nothing
    assert effect["interior_max"] < 2e-5


def test_the_constant_passes_maxpool_and_is_scaled_by_upsample():
    model = build(conv(16, 3), "[maxpool]\nsize=2\nstride=2\n", "[upsample]\nstride=2\nscale=0.5\n", conv(16, 1),
                  head_conv(), HEAD)
    zero_gamma(model, {0: [0, 6, 7, 13]}, np.random.default_rng(5))
    pruned = prune_channels(model, {0: mask(16, [0, 6, 7, 13])})
    x = images(model)
    np.testing.assert_allclose(outputs(pruned, x)[0], outputs(model, x)[0], atol=2e-5)


def test_zero_gamma_3x3_consumer_differs_only_at_the_border():
    model = build(*THREE_BY_THREE)
    zero_gamma(model, {0: [2, 3, 11]}, np.random.default_rng(2))
    pruned = prune_channels(model, {0: mask(16, [2, 3, 11])})
    x = images(model, 4)
    diff = np.abs(outputs(pruned, x)[0] - outputs(model, x)[0])          # (4, 18, 8, 8)
    assert diff[..., 1:-1, 1:-1].max() < 2e-5   # conv1's padded ring, pooled 2x2, is the outer ring of the head
    effect = border_effect(model, pruned, x)
    head = effect["heads"][0]
    assert (head["border_cells"], head["interior_cells"]) == (64 - 36, 36)
    assert effect["interior_max"] < 2e-5
    assert effect["border_max"] == pytest.approx(diff.max(), rel=1e-6) and effect["border_max"] > 1e-3
    ring = np.ones((8, 8), bool)
    ring[1:-1, 1:-1] = False
    assert effect["border_mean"] == pytest.approx(diff[..., ring].mean(), rel=1e-6)
    # With beta = 0 the removed channels output 0, what the padding holds: no border effect either.
    set_bn(model, 0, [2, 3, 11], beta=0.0)
    assert border_effect(model, prune_channels(model, {0: mask(16, [2, 3, 11])}), x)["border_max"] < 2e-5


# ---------------------------------------------------------------- routes on Darknet's yolov3-tiny

def zeroing_reference(model, consumers, constants):
    """The unpruned model with each consumer's removed input channels zeroed and their constants
    folded by hand, one channel at a time: what the pruned model must equal at every cell."""
    reference = copy.deepcopy(model)
    with torch.no_grad():
        for layer, channels in consumers.items():
            conv, bn = reference.layers[layer].conv, reference.layers[layer].bn
            weight = conv.weight.double()
            for c in channels:
                bn.running_mean -= (constants[layer][c] * weight[:, c].sum(dim=(1, 2))).float()
                conv.weight[:, c] = 0
    return reference


def test_route_consumers_get_the_right_slices_on_yolov3_tiny():
    model = randomised(stock())
    rng = np.random.default_rng(3)
    # 8 is read by maxpool 9 -> conv 10 and by route 20 = [19, 8]; 13 by conv 14 and route 17 -> conv 18;
    # 18 by upsample 19 -> route 20 -> conv 21.
    removed = {8: sorted(rng.choice(256, 40, replace=False)), 13: sorted(rng.choice(256, 24, replace=False)),
               18: sorted(rng.choice(128, 16, replace=False))}
    zero_gamma(model, removed, rng)
    keep = {i: mask(model.layers[i].conv.out_channels, r) for i, r in removed.items()}
    pruned = prune_channels(model, keep)
    assert [pruned.sections[1 + i].get_int("filters") for i in (8, 13, 18)] == [216, 232, 112]
    kept = {i: np.flatnonzero(k) for i, k in keep.items()}
    w = {i: model.layers[i].conv.weight for i in (10, 14, 18, 21)}
    route_inputs = np.concatenate([kept[18], 128 + kept[8]])   # route 20: [kept of 19] ++ [kept of 8] at offset 128
    assert torch.equal(pruned.layers[21].conv.weight, w[21][:, route_inputs])
    assert torch.equal(pruned.layers[18].conv.weight, w[18][kept[18]][:, kept[13]])
    assert torch.equal(pruned.layers[10].conv.weight, w[10][:, kept[8]])
    assert torch.equal(pruned.layers[14].conv.weight, w[14][:, kept[13]])

    beta = {i: leaky(model.layers[i].bn.bias.detach().double().numpy()) for i in removed}
    constants = {10: beta[8], 14: beta[13], 18: beta[13], 21: np.concatenate([beta[18], beta[8]])}
    consumers = {10: removed[8], 14: removed[13], 18: removed[13],
                 21: list(removed[18]) + [128 + c for c in removed[8]]}
    reference = zeroing_reference(model, consumers, constants)
    x = images(model)
    for got, want in zip(outputs(pruned, x), outputs(reference, x)):
        np.testing.assert_allclose(got, want, atol=1e-4)
    # With beta = 0 as well nothing is left to fold, and the pruned model is the original at every cell.
    for i, channels in removed.items():
        set_bn(model, i, channels, beta=0.0)
    for got, want in zip(outputs(prune_channels(model, keep), x), outputs(model, x)):
        np.testing.assert_allclose(got, want, atol=1e-4)


def test_pruned_files_load_in_opencv_and_the_darknet_reader(tmp_path):
    model = randomised(stock(96))
    pruned, report = prune(model, "gamma", percentile=40)
    after = {i: layer["after"] for i, layer in report["layers"].items()}
    assert all(n % 8 == 0 for n in after.values())
    assert sum(after.values()) < sum(layer["before"] for layer in report["layers"].values())
    (tmp_path / "p.cfg").write_text(pruned.cfg_text())
    write_darknet_weights(pruned, tmp_path / "p.weights")
    net = cv2.dnn.readNetFromDarknet(str(tmp_path / "p.cfg"), str(tmp_path / "p.weights"))
    x = images(model, 1)
    net.setInput(x)
    heads = [f"conv_{head.layer - 1}" for head in yolo_heads(pruned.sections)]
    for got, want in zip(net.forward(heads), outputs(pruned, x)):
        np.testing.assert_allclose(got, want, atol=1e-4 * max(1.0, np.abs(want).max()))
    reloaded = DarknetModel.from_cfg_text((tmp_path / "p.cfg").read_text())
    read_darknet_weights(reloaded, tmp_path / "p.weights")   # its length check is Darknet's weight count check
    assert all(torch.equal(v, reloaded.state_dict()[k]) for k, v in pruned.state_dict().items()
               if not k.endswith("num_batches_tracked"))
    with pytest.raises(UserError, match=r"p.weights: truncated at byte \d+: convolutional layer"):
        read_darknet_weights(randomised(stock(96)), tmp_path / "p.weights")   # the unpruned cfg refuses them
    assert report["parameters"] == {"before": 8_669_876, "after": count_parameters(reloaded)}
    assert report["parameters"]["after"] == model_size(pruned.sections).parameters


# ---------------------------------------------------------------- the rules

def test_ab_rule_by_hand_with_kernel_and_feature_map_areas():
    model = build(*ONE_BY_ONE)
    set_bn(model, 0, gamma=1.0, beta=0.5, mean=0.0, var=1.0)
    set_bn(model, 1, gamma=1.0, beta=0.5, mean=0.0, var=1.0)
    # conv0 thresholds: 1/(3 inputs x 3x3) = 0.037 (kernel), 1/(3 x 16x16) = 0.0013 (feature map)
    set_bn(model, 0, [2, 5, 7, 9, 12], gamma=[0.02, 0.001, 0.001, -0.02, 0.05], beta=[0, 5e-5, 0.01, -5e-5, 0])
    # conv1 thresholds: 1/(16 x 1x1) = 0.0625, 1/(16 x 16x16) = 0.000244. Channel 4: beta = 0.003 but
    # b = beta - mean * a = 0.003 - 30 * 1e-4 = 0; channel 6: gamma 1e-4 but a = 1e-4 / sqrt(0.01) = 1e-3.
    set_bn(model, 1, [3, 4, 6], gamma=[0.05, 1e-4, 1e-4], beta=[0, 0.003, 0], mean=[0, 30, 0],
           var=[1, 1, 0.01 - BN_EPS])
    guards = dict(min_channels=1, multiple=1)
    kernel = select_channels(model, "ab", **guards)
    assert {i: np.flatnonzero(~k).tolist() for i, k in kernel.items()} == {0: [2, 5, 9], 1: [3, 4, 6]}
    feature_map = select_channels(model, "ab", threshold_area="feature_map", **guards)
    assert {i: np.flatnonzero(~k).tolist() for i, k in feature_map.items()} == {0: [5], 1: [4]}
    _, report = prune(model, "ab", threshold_area="feature_map", **guards)
    assert report["layers"][0]["thresholds"] == {"a": 1 / 768, "b": 1e-4}
    assert report["layers"][1]["thresholds"] == {"a": 1 / 4096, "b": 1e-4}
    assert report["layers"][1]["abs_a"][6] == pytest.approx(1e-3, rel=1e-5)


def test_gamma_and_a_rules_use_one_global_percentile():
    model = build(*ONE_BY_ONE)
    c = np.arange(16)
    sign = np.where(c % 2, -1.0, 1.0)
    # |gamma|: conv0 holds 0.1 .. 1.6, conv1 1.7 .. 3.2; |a|: the other way round.
    gamma0, gamma1 = sign * (c + 1) / 10, sign * (c + 17) / 10
    a0, a1 = (c + 17) / 10, (c + 1) / 10
    set_bn(model, 0, gamma=gamma0, var=(gamma0 / a0) ** 2 - BN_EPS)
    set_bn(model, 1, gamma=gamma1, var=(gamma1 / a1) ** 2 - BN_EPS)
    guards = dict(min_channels=1, multiple=1)
    # The 25th percentile of 0.1 .. 3.2 is 0.875: the 8 smallest go, all from one layer
    # (a per-layer percentile would take 4 from each).
    by_gamma = select_channels(model, "gamma", percentile=25, **guards)
    assert by_gamma[0].tolist() == [False] * 8 + [True] * 8 and by_gamma[1].all()
    by_a = select_channels(model, "a", percentile=25, **guards)
    assert by_a[0].all() and by_a[1].tolist() == [False] * 8 + [True] * 8
    _, report = prune(model, "a", percentile=25, **guards)
    assert report["layers"][0]["thresholds"]["a"] == pytest.approx(0.875)
    assert (report["layers"][0]["after"], report["layers"][1]["after"]) == (16, 8)


def test_layer_scope_takes_the_percentile_in_each_layer():
    model = build(*ONE_BY_ONE)
    c = np.arange(16)
    # |gamma| of conv0: 0.1 .. 1.6 in a shuffled order, conv1: 1.7 .. 3.2; a = gamma (var = 1 - eps).
    order = np.array([5, 12, 0, 9, 14, 3, 7, 1, 10, 15, 2, 8, 13, 6, 11, 4])
    set_bn(model, 0, gamma=(order + 1) / 10, var=1.0 - BN_EPS)
    set_bn(model, 1, gamma=(c + 17) / 10, var=1.0 - BN_EPS)
    guards = dict(min_channels=1, multiple=1)
    # The 25th percentile of each layer's 16 values falls between its 4th and 5th smallest:
    # conv0 loses the channels holding 0.1 .. 0.4 (orders 0..3), conv1 its first four.
    for rule in ("gamma", "a"):
        keep = select_channels(model, rule, percentile=25, scope="layer", **guards)
        assert np.flatnonzero(~keep[0]).tolist() == [2, 5, 7, 10]
        assert np.flatnonzero(~keep[1]).tolist() == [0, 1, 2, 3]
    _, report = prune(model, "a", percentile=25, scope="layer", **guards)
    assert report["layers"][0]["thresholds"]["a"] == pytest.approx(0.475)    # 0.4 + 0.75 * (0.5 - 0.4)
    assert report["layers"][1]["thresholds"]["a"] == pytest.approx(2.075)


# ---------------------------------------------------------------- guards

def test_min_channels_keeps_the_largest_a():
    model = build(*ONE_BY_ONE)
    set_bn(model, 0, gamma=1e-4 * (np.arange(16) + 1), beta=0.0, mean=0.0, var=1.0)   # all under 1/27
    set_bn(model, 0, [0], gamma=-0.0099)
    keep = select_channels(model, "ab", min_channels=3, multiple=1)
    assert np.flatnonzero(keep[0]).tolist() == [0, 14, 15]
    assert select_channels(model, "ab", min_channels=1, multiple=8)[0].sum() == 8   # never pruned to nothing


def test_kept_counts_round_up_to_the_multiple_but_never_above_the_layer():
    model = build(conv(20, 3), conv(24, 1), head_conv(), HEAD)
    set_bn(model, 0, gamma=1.0, beta=0.5)
    set_bn(model, 1, gamma=1.0, beta=0.5)
    set_bn(model, 0, [3, 17], gamma=0.0, beta=0.0)
    small = [1, 2, 4, 6, 9, 10, 13, 15, 18, 20, 22]
    set_bn(model, 1, small, gamma=1e-3 * np.arange(1, 12), beta=0.0, mean=0.0, var=1.0)
    keep = select_channels(model, "ab", min_channels=1, multiple=8)
    assert keep[0].all()    # 18 kept rounds to 24: capped at the layer's 20
    # 13 kept round to 16: the 3 largest |a| of the 11 below threshold come back (channels 18, 20, 22)
    assert keep[1].sum() == 16 and np.flatnonzero(~keep[1]).tolist() == small[:8]
    assert select_channels(model, "ab", min_channels=1, multiple=1)[1].sum() == 13


def test_a_network_with_a_grouped_conv_prunes_its_other_convs_exactly():
    # 0 conv 3x3 (feeds the grouped conv: kept whole), 1 grouped conv (groups=2: never pruned, and
    # copied whole with its in/groups-wide kernel), 2 conv 1x1 (pruned), head conv, yolo
    grouped = conv(16, 3).replace("stride=1\n", "stride=1\ngroups=2\n")
    model = build(conv(16, 3), grouped, conv(16, 1), head_conv(), HEAD)
    assert model.layers[1].conv.groups == 2
    removed = {2: [0, 5, 6]}
    zero_gamma(model, removed, np.random.default_rng(3))
    assert sorted(select_channels(model, "gamma", percentile=10)) == [2]
    pruned = prune_channels(model, {2: mask(16, removed[2])})
    assert [s.get_int("filters") for s in pruned.sections[1:5]] == [16, 16, 13, 18]
    torch.testing.assert_close(pruned.layers[1].conv.weight, model.layers[1].conv.weight)
    x = images(model)
    np.testing.assert_allclose(outputs(pruned, x)[0], outputs(model, x)[0], atol=2e-5)


def test_yolo_feeding_shortcut_and_protected_convs_are_never_pruned():
    # 0 conv, 1 conv, 2 shortcut(1 + 0), 3 conv, 4 head conv WITH batch norm, 5 yolo
    model = build(conv(16, 3), conv(16, 3), "[shortcut]\nfrom=-2\nactivation=linear\n", conv(16, 1),
                  head_conv(bn=True), HEAD)
    for i in (0, 1, 3, 4):
        set_bn(model, i, gamma=0.0, beta=0.0)   # everything is below every threshold
    keep = select_channels(model, "ab", min_channels=1, multiple=1)
    assert list(keep) == [3] and keep[3].sum() == 1
    assert select_channels(model, "ab", min_channels=1, multiple=1, protect=[3]) == {}
    for layer in (1, 4):
        with pytest.raises(UserError, match=r"\[shortcut\] or \[yolo\]"):
            prune_channels(model, {layer: mask(model.layers[layer].conv.out_channels, [0])})
    stock_keep = select_channels(randomised(stock(64)), "gamma", percentile=90)
    assert sorted(stock_keep) == [0, 2, 4, 6, 8, 10, 12, 13, 14, 18, 21]   # not 15 and 22, the head convs


def test_a_conv_read_by_a_grouped_route_is_pruned_alike_in_each_group():
    # 0 conv(16); 1 route 0, groups=2, group_id=1 (channels 8..15); 2 conv(8); 3 route [2, 0]; 4 head; 5 yolo
    model = build(conv(16, 3), "[route]\nlayers=-1\ngroups=2\ngroup_id=1\n", conv(8, 1), "[route]\nlayers=-1,0\n",
                  head_conv(), HEAD)
    set_bn(model, 0, gamma=1.0, beta=0.5)
    set_bn(model, 0, [1, 2, 9], gamma=0.0, beta=0.0)
    keep = select_channels(model, "ab", min_channels=1, multiple=1)
    # channel j of each group goes together: 1 and 9 both may go; 2 may but 10 may not
    assert np.flatnonzero(~keep[0]).tolist() == [1, 9]
    assert select_channels(model, "ab", min_channels=1, multiple=8)[0].all()   # 2 x 7 units rounds to 16
    zero_gamma(model, {0: [1, 9]}, np.random.default_rng(4))   # what they leave is folded
    pruned = prune_channels(model, {0: keep[0]})
    local = [0, 2, 3, 4, 5, 6, 7]           # channel 9 is channel 1 of group 1
    assert torch.equal(pruned.layers[2].conv.weight, model.layers[2].conv.weight[:, local])
    x = images(model)
    np.testing.assert_allclose(outputs(pruned, x)[0], outputs(model, x)[0], atol=2e-5)
    with pytest.raises(UserError, match="same number of channels kept in each group"):
        prune_channels(model, {0: mask(16, [1])})


# ---------------------------------------------------------------- purity, report, options

def test_pruning_leaves_the_input_model_unchanged():
    model = randomised(stock(64)).train()
    sections = copy.deepcopy(model.sections)
    text = model.cfg_text()
    state = {k: v.clone() for k, v in model.state_dict().items()}
    pruned, _ = prune(model, "gamma", percentile=50)
    border_effect(model, pruned, images(model))
    assert model.sections == sections and model.cfg_text() == text and model.training and pruned.training
    assert all(s.options == t.options for s, t in zip(model.sections, sections))
    with torch.no_grad():
        for p in pruned.parameters():
            p.zero_()
        for b in pruned.buffers():
            b.zero_()
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in state.items())   # no shared storage


def test_report_counts_parameters_and_bflops_exactly():
    model = build(*ONE_BY_ONE)
    set_bn(model, 0, range(5), gamma=0.0, beta=0.0)
    set_bn(model, 1, range(9), gamma=0.0, beta=0.0)
    pruned, report = prune(model, "ab", min_channels=1, multiple=1)
    k0, k1 = 11, 7
    assert [report["layers"][i]["after"] for i in (0, 1)] == [k0, k1]
    assert report["layers"][1]["kept"] == list(range(9, 16))
    # conv0: 3x3x3 weights + gamma, beta per filter; conv1: k0 x 1x1 + 2; head: k1 + bias, 18 filters
    assert report["parameters"] == {"before": 16 * 29 + 16 * 18 + 18 * 17,
                                    "after": k0 * 29 + k1 * (k0 + 2) + 18 * (k1 + 1)}
    pixels = 16 * 16
    assert report["bflops"]["after"] == pytest.approx(2 * pixels * (27 * k0 + k0 * k1 + k1 * 18) / 1e9, rel=1e-12)
    assert report["bflops"]["before"] == pytest.approx(2 * pixels * (27 * 16 + 16 * 16 + 16 * 18) / 1e9, rel=1e-12)


@pytest.mark.parametrize("options, words", [
    (dict(rule="l1"), "pruning rule 'l1' is not one of ab, gamma, a"),
    (dict(rule="gamma"), "the gamma rule needs a percentile between 0 and 100, got None"),
    (dict(rule="a", percentile=120), "needs a percentile between 0 and 100, got 120"),
    (dict(rule="ab", percentile=10), "percentile is for the gamma and a rules"),
    (dict(rule="ab", threshold_area="image"), "threshold_area 'image' is not one of kernel, feature_map"),
    (dict(rule="ab", multiple=0), "min_channels and multiple must be at least 1"),
    (dict(rule="a", percentile=10, scope="net"), "scope 'net' is not one of global, layer"),
])
def test_bad_options_are_user_errors(options, words):
    with pytest.raises(UserError, match=words.replace("(", r"\(").replace(")", r"\)")):
        select_channels(build(*ONE_BY_ONE), **options)
    with pytest.raises(UserError, match="unknown pruning options: colour"):
        prune(build(*ONE_BY_ONE), "ab", colour=1)
