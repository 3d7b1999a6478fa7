"""The fixed-point format: rounding and overflow modes by hand, text form, exponent search."""

import numpy as np
import pytest
import torch

from toolchain.fixedpoint import engine
from toolchain.fixedpoint.exponents import best_exponent, quantization_error
from toolchain.fixedpoint.format import ROUNDINGS, Fixed, shift_round


@pytest.mark.parametrize("value,expected", [
    # value in steps of 0.25: floor, half_up, half_even, toward_zero
    (0.375, (1, 2, 2, 1)),       # 1.5 steps
    (-0.375, (-2, -1, -2, -1)),  # -1.5
    (0.125, (0, 1, 0, 0)),       # 0.5
    (-0.625, (-3, -2, -2, -2)),  # -2.5
    (-0.3, (-2, -1, -1, -1)),    # -1.2
    (0.7, (2, 3, 3, 2)),         # 2.8
])
def test_rounding_modes_by_hand(value, expected):
    got = tuple(int(Fixed(8, 2, rounding=r).quantize(value)[0]) for r in ROUNDINGS)
    assert got == expected


def test_overflow_saturate_and_wrap():
    signed = Fixed(4, 0)                  # -8..7
    words, count = signed.quantize([9, -9, 8, 7, -8])
    assert words.tolist() == [7, -8, 7, 7, -8] and count == 3
    words, count = signed.with_(overflow="wrap").quantize([9, -9, 8, 7, -8, 23])
    assert words.tolist() == [-7, 7, -8, 7, -8, 7] and count == 4
    unsigned = Fixed(4, 0, signed=False)  # 0..15
    assert unsigned.quantize([-1, 17, 15])[0].tolist() == [0, 15, 15]
    assert unsigned.with_(overflow="wrap").quantize([-1, 17, 16])[0].tolist() == [15, 1, 0]


@pytest.mark.parametrize("word,expected", [
    # word at exponent 3, to exponent 1 (shift right by 2): floor, half_up, half_even, toward_zero
    (13, (3, 3, 3, 3)),      # 3.25
    (-13, (-4, -3, -3, -3)),  # -3.25
    (14, (3, 4, 4, 3)),      # 3.5
    (-14, (-4, -3, -4, -3)),  # -3.5
    (10, (2, 3, 2, 2)),      # 2.5
    (-10, (-3, -2, -2, -2)),  # -2.5
    (-15, (-4, -4, -4, -3)),  # -3.75
])
def test_requantize_shifts_by_hand(word, expected):
    got = tuple(int(Fixed(8, 1, rounding=r).requantize(word, from_exp=3)[0]) for r in ROUNDINGS)
    assert got == expected


def test_left_shift_is_exact_and_saturates():
    assert Fixed(8, 4).requantize([3, -3], from_exp=1)[0].tolist() == [24, -24]
    words, count = Fixed(8, 4).requantize([100], from_exp=1)
    assert words.tolist() == [127] and count == 1


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])     # int64 runs format.shift_round itself
@pytest.mark.parametrize("rounding", ROUNDINGS)
def test_engine_float_shifts_equal_integer_shifts(dtype, rounding):
    words = np.random.default_rng(0).integers(-(1 << 20), 1 << 20, 5000)
    words[:8] = [0, 1, -1, 2, -2, 3, -3, 1 << 19]
    for shift in (1, 2, 5, 9):
        expected = shift_round(words, shift, rounding)
        got = engine.shift_round(torch.as_tensor(words).to(dtype), shift, rounding).to(torch.int64).numpy()
        assert np.array_equal(got, expected), (shift, rounding, dtype)


def test_text_form_round_trips():
    assert str(Fixed(12, 9)) == "fixed<12,9>"
    assert str(Fixed(5, 0, signed=False, rounding="floor", overflow="wrap")) == "ufixed<5,0,floor,wrap>"
    assert str(Fixed(8, -3, rounding="half_even")) == "fixed<8,-3,half_even,saturate>"
    for text in ("fixed<12,9>", "ufixed<5,0,floor,wrap>", "fixed<8,-3,half_even,saturate>", " fixed< 16 , 2 > "):
        assert Fixed.parse(str(Fixed.parse(text))) == Fixed.parse(text)
    for bad in ("fixed<12>", "fix<1,2>", "fixed<12,9,round,saturate>", "fixed<0,1>"):
        with pytest.raises(ValueError):
            Fixed.parse(bad)


def test_value_of_a_word_follows_seed_001():
    # x = sum_i B_i 2^-exp 2^i: the pattern 1111 0000 0101 of a 12-bit word with exp 9
    fmt = Fixed(12, 9)
    word = fmt.from_unsigned(0xF05)
    assert word == 0xF05 - 4096 == -251
    assert fmt.to_float(word) == pytest.approx(-251 / 512)
    assert fmt.to_unsigned(-1) == 0xFFF and fmt.to_unsigned(-251) == 0xF05
    assert (Fixed(12, 9).min_int, Fixed(12, 9).max_int, Fixed(5, 0, False).max_int) == (-2048, 2047, 31)


def test_best_exponent_is_the_argmin():
    rng = np.random.default_rng(1)
    values = rng.normal(0, 0.3, 500)
    fmt = Fixed(8, 0)
    for norm in ("l1", "l2", "linf"):
        errors = {e: quantization_error(values, fmt.with_(exp=e), norm) for e in range(-10, 25)}
        best = min(errors.values())
        assert best_exponent(values, fmt, norm) == max(e for e, err in errors.items() if err == best)


def test_best_exponent_by_hand():
    # max |v| = 1.2 in 8 bits: exp 6 (step 1/64, range +-2) holds it without saturation,
    # exp 7 would saturate 1.2 to 127/128 (error 0.208): for l2 over these values exp 6 wins.
    assert best_exponent([1.2, -0.5, 0.25], Fixed(8, 0), "l2") == 6
    # All-zero weights: the finest exponent whose range is still +-1.
    assert best_exponent([0.0, 0.0], Fixed(8, 0), "l2") == 7
