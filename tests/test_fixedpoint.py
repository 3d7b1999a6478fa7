"""The fixed-point format: rounding and overflow modes by hand, text form, exponent search."""

import numpy as np
import pytest
import torch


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


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.int64])
@pytest.mark.parametrize("rounding", ROUNDINGS)
def test_tensor_shifts_equal_numpy_integer_shifts(dtype, rounding):
    words = np.random.default_rng(0).integers(-(1 << 20), 1 << 20, 5000)
    words[:8] = [0, 1, -1, 2, -2, 3, -3, 1 << 19]
    for shift in (1, 2, 5, 9):
        expected = shift_round(words, shift, rounding)
        got = shift_round(torch.as_tensor(words).to(dtype), shift, rounding).to(torch.int64).numpy()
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


# The exponent search on hand-made data. All cases use a 4-bit signed word (-8..7, half_up,
# saturate); at exponent e a value v becomes the word clip(floor(v * 2^e + 0.5), -8, 7), worth
# word * 2^-e. Every figure below is in exact binary fractions, so equal errors are equal floats.
WORD4 = Fixed(4, 0)


def test_ties_go_to_the_larger_exponent_even_past_no_saturation():
    """Several exponents give the same least error: the largest (finest step) wins, also when it saturates."""
    # [1.0, -0.5]: no saturation up to floor(log2(7 / 1)) = 2.
    #   e=0: 1 -> 1, -0.5 -> floor(0) = 0 (err 0.5)        e=1: 2, -1 exact       e=2: 4, -2 exact
    #   e=3: 8 -> 7 = 0.875 (err 0.125), -4 exact          e=-1: 0.5 -> 1 = 2 (err 1)
    # Error 0 at e=1 and e=2 in every norm: e=2.
    for norm in ("l1", "l2", "linf"):
        assert best_exponent([1.0, -0.5], WORD4, norm) == 2, norm
    # [4.0, 0.5]: no saturation up to floor(log2(7 / 4)) = 0 (4 * 2 = 8 > 7).
    #   e=-2 (step 4): 4 -> 1 exact, 0.5 -> floor(0.625) = 0 (err 0.5)
    #   e=-1 (step 2): 4 -> 2 exact, 0.5 -> floor(0.75) = 0 (err 0.5)
    #   e=0:           4 exact,      0.5 -> floor(1.0) = 1 = 1 (err 0.5)
    #   e=1:           4 -> 8 -> 7 = 3.5 (err 0.5), 0.5 -> 1 exact
    #   e=2:           4 -> 16 -> 7 = 1.75 (err 2.25), 0.5 exact
    #   e=-3 (step 8): 4 -> floor(1.0) = 1 = 8 (err 4)
    # l1 and linf: 0.5 at e = -2, -1, 0, 1; l2: sqrt(0.25) at the same four. The tie goes to e=1,
    # one step past no saturation (a search that kept the first of equals would say -2).
    for norm in ("l1", "l2", "linf"):
        assert best_exponent([4.0, 0.5], WORD4, norm) == 1, norm


@pytest.mark.parametrize("norm,values,expected", [
    # l1, [4] + ten 0.25s; no saturation up to e=0 (4 * 2 = 8 > 7).
    #   e=-2..0: 4 exact; 0.25 -> 0 (err 0.25) x10                      l1 = 2.5
    #   e=1:     4 -> 8 -> 7 = 3.5 (err 0.5); 0.5 -> 1 = 0.5 (err 0.25) x10  l1 = 3.0
    #   e=2:     4 -> 16 -> 7 = 1.75 (err 2.25); 0.25 -> 1 exact         l1 = 2.25   <- two steps past
    #   e=3:     4 -> 7 = 0.875 (err 3.125); 0.25 -> 2 exact             l1 = 3.125
    #   e=4:     4 -> 7/16 (err 3.5625); 0.25 -> 4 exact                 l1 = 3.5625
    #   e=5:     0.25 -> 8 -> 7 = 7/32 (err 1/32) x10, 4 -> 7/32 (err 3.78125)  l1 = 4.09375
    ("l1", [4.0] + [0.25] * 10, 2),
    # l2, [4] + eight 0.5s.
    #   e=-2..0: 4 exact; 0.5 -> 0 (e<0) or 1 (e=0), err 0.5 x8          l2^2 = 2.0
    #   e=1:     4 -> 7 = 3.5 (err 0.5); 0.5 -> 1 exact                  l2^2 = 0.25   <- saturates
    #   e=2:     4 -> 7 = 1.75 (err 2.25); 0.5 exact                     l2^2 = 5.0625
    #   e=3:     err 3.125, rest exact; e=4: 0.5 -> 8 -> 7 = 7/16 (err 1/16) x8, 4 -> err 3.5625
    ("l2", [4.0] + [0.5] * 8, 1),
    # linf, [3.75] + eight 0.5s; no saturation up to floor(log2(7 / 3.75)) = 0 (3.75 * 2 = 7.5).
    #   e=-2: 3.75 -> floor(1.4375) = 1 = 4 (err 0.25); 0.5 -> 0 (err 0.5)   linf = 0.5
    #   e=-1: 3.75 -> floor(2.375) = 2 = 4 (err 0.25); 0.5 -> 0 (err 0.5)    linf = 0.5
    #   e=0:  3.75 -> floor(4.25) = 4 (err 0.25); 0.5 -> 1 (err 0.5)         linf = 0.5
    #   e=1:  3.75 -> floor(8.0) = 8 -> 7 = 3.5 (err 0.25); 0.5 exact        linf = 0.25  <- saturates
    #   e=2:  3.75 -> 15 -> 7 = 1.75 (err 2.0)                               linf = 2.0
    #   e=-3: 3.75 -> floor(0.96875) = 0 (err 3.75)                          linf = 3.75
    ("linf", [3.75] + [0.5] * 8, 1),
])
def test_saturating_an_outlier_wins_when_it_costs_less(norm, values, expected):
    """The search goes past 'no saturation': clipping one outlier can beat coarsening every small value."""
    assert best_exponent(values, WORD4, norm) == expected
    assert WORD4.with_(exp=expected).quantize(values)[1] == 1      # the winner does saturate the outlier


def test_the_norms_choose_different_exponents():
    """One data set where l1, l2 and linf each pick their own exponent: the norm key is used."""
    # [4] + three 0.375s + eight 0.25s; no saturation up to e=0 (4 * 2 = 8 > 7).
    #            4                     0.375 (x3)                   0.25 (x8)
    #   e=-2..0: exact                 -> 0 (err 0.375) at e<0,     -> 0 (err 0.25)
    #                                  floor(0.875) = 0 at e=0
    #   e=1:     8 -> 7 = 3.5 (0.5)    floor(1.25) = 1 = 0.5 (0.125)  1 = 0.5 (0.25)
    #   e=2:     16 -> 7 = 1.75 (2.25) floor(2.0) = 2 = 0.5 (0.125)   1 = 0.25 exact
    #   e=3:     7 = 0.875 (3.125)     3 = 0.375 exact                2 exact
    #   e=-3:    floor(1.0) = 1 = 8 (4)
    #   l1:   e<=0: 3 * 0.375 + 8 * 0.25 = 3.125;  e=1: 0.5 + 0.375 + 2 = 2.875;  e=2: 2.25 + 0.375 = 2.625;
    #         e=3: 3.125                                                              -> l1 picks 2
    #   l2^2: e<=0: 3 * 0.140625 + 8 * 0.0625 = 0.921875;  e=1: 0.25 + 3 * 0.015625 + 0.5 = 0.796875;
    #         e=2: 5.0625 + 0.046875 = 5.109375                                       -> l2 picks 1
    #   linf: e=-2..0: 0.375 (a tie, to the largest: 0);  e=1: 0.5;  e=2: 2.25         -> linf picks 0
    values = [4.0] + [0.375] * 3 + [0.25] * 8
    assert {norm: best_exponent(values, WORD4, norm) for norm in ("l1", "l2", "linf")} == {"l1": 2, "l2": 1, "linf": 0}


def test_quantization_error_in_each_norm_by_hand():
    """The three norms of one error vector, and the saturation counted in the error."""
    # At e=1 (step 0.5): 4 -> 8 -> 7 = 3.5 (err 0.5), 0.375 -> floor(1.25) = 1 = 0.5 (err 0.125),
    # -0.25 -> floor(0) = 0 (err 0.25): l1 0.875, l2 sqrt(0.25 + 0.015625 + 0.0625) = sqrt(0.328125), linf 0.5.
    values, fmt = [4.0, 0.375, -0.25], WORD4.with_(exp=1)
    assert quantization_error(values, fmt, "l1") == 0.875
    assert quantization_error(values, fmt, "l2") == pytest.approx(0.328125 ** 0.5, rel=1e-15)
    assert quantization_error(values, fmt, "linf") == 0.5
    # A wrapping format is measured as it would saturate (the search never wraps): still 0.5 on the 4.
    assert quantization_error(values, fmt.with_(overflow="wrap"), "linf") == 0.5
    with pytest.raises(ValueError, match="unknown norm"):
        quantization_error(values, fmt, "l3")
