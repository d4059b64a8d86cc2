"""The memory requests of the jobs (stages.resources)."""

from __future__ import annotations

import pytest

from stages.resources import RENDER_PER_MEGAPIXEL_MB, render_mem_mb


def test_render_request_takes_a_side_or_width_and_height():
    square = render_mem_mb(1.0, 512)
    assert render_mem_mb(1.0, [512, 512]) == pytest.approx(square)
    wide = render_mem_mb(1.0, [1024, 256])  # the same pixels as 512 x 512
    assert wide == pytest.approx(square)
    assert render_mem_mb(1.0, (640, 480)) - render_mem_mb(1.0, 1) == pytest.approx(
        RENDER_PER_MEGAPIXEL_MB * (640 * 480 - 1) / 2**20
    )
