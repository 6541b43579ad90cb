"""Image transforms move image pixels and pixel coordinates identically."""

import itertools

import numpy as np
import pytest

from engine.config import ImageTransform
from engine.imagetransform import apply_to_image, apply_to_points, output_shape

H, W = 30, 40


def marked_image(u, v):
    img = np.zeros((H, W), np.float32)
    img[v, u] = 1.0
    return img


CASES = [ImageTransform(flip_horizontal=fh, flip_vertical=fv, rotate_deg=r, crop=c)
         for fh, fv, r, c in itertools.product([False, True], [False, True], [0, 90, 180, 270],
                                               [None, [5, 3, 30, 20]])]


@pytest.mark.parametrize("tf", CASES)
def test_a_marked_pixel_lands_where_its_coordinates_say(tf):
    u, v = 17, 9
    out = apply_to_image(marked_image(u, v), tf)
    assert out.shape == output_shape(tf, (H, W))
    rows, cols = np.nonzero(out)
    assert len(rows) == 1
    pu, pv = apply_to_points([[u, v]], tf, (H, W))[0]
    assert (pu, pv) == (cols[0], rows[0])


def test_rotation_90_is_counter_clockwise_as_displayed():
    # the top-right corner goes to the top-left when the image turns counter-clockwise
    out = apply_to_image(marked_image(W - 1, 0), ImageTransform(rotate_deg=90))
    assert out[0, 0] == 1.0 and out.shape == (W, H)


def test_scale_keeps_pixel_edges_and_centres():
    tf = ImageTransform(scale=0.5)
    assert output_shape(tf, (H, W)) == (15, 20)
    # the image centre stays the image centre; the outer pixel edge stays the edge
    assert np.allclose(apply_to_points([[(W - 1) / 2, (H - 1) / 2]], tf, (H, W)), [[9.5, 7.0]])
    assert np.allclose(apply_to_points([[-0.5, -0.5]], tf, (H, W)), [[-0.5, -0.5]])
    big = np.zeros((H, W), np.float32)
    big[10:20, 20:30] = 1                       # a block at u 20..29, v 10..19
    small = apply_to_image(big, tf)
    assert small[5:10, 10:15].min() == 1.0 and small.sum() == 25


def test_crop_outside_the_image_is_refused():
    with pytest.raises(ValueError, match="outside"):
        apply_to_image(np.zeros((H, W)), ImageTransform(crop=[50, 0, 10, 10]))
