"""Deep EXR sample files: bit-exact round trip, metadata, standard tools, errors."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from cinelens.errors import ImageIOError, SampleError
from cinelens.image import write_exr
from cinelens.samples import CHANNELS, SampleBuffer
from cinelens.samples.deepexr import DEEP_CHANNELS, read_deep_exr, write_deep_exr
from cinelens.trace import Tracer, paper_frame


@pytest.fixture(scope="module")
def traced():
    f = paper_frame(40, shutter=(-0.25, 0.25), cube_motion_mm=(15.0, 5.0, -20.0))
    return Tracer(f, overscan_px=3).trace()


def test_round_trip_is_bit_exact(tmp_path, traced):
    path = write_deep_exr(tmp_path / "s.exr", traced)
    back = read_deep_exr(path)
    assert len(back) == len(traced)
    for name in CHANNELS:
        assert torch.equal(getattr(back, name), getattr(traced, name)), name
    assert back.id_to_path == traced.id_to_path
    assert back.metadata == traced.metadata
    assert (back.width_px, back.height_px, back.overscan_px, back.shutter) == (
        traced.width_px,
        traced.height_px,
        traced.overscan_px,
        traced.shutter,
    )
    assert bool((back.motion != 0).any())  # the moving cube came through


def test_arbitrary_values_and_negative_positions_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    n = 500
    xy = rng.uniform(-6, 26, size=(n, 2)).astype(np.float32)
    pix = np.floor(xy[:, 1]) * 1000 + np.floor(xy[:, 0])
    order = np.argsort(pix, kind="stable")  # pixel order, as the tracer emits
    ids = rng.integers(-1, 2**31 - 1, n).astype(np.int32)
    ids[:3] = [-1, 0, 2**31 - 1]
    buf = SampleBuffer(
        film_xy=torch.tensor(xy[order]),
        rgb=torch.tensor(rng.normal(size=(n, 3)).astype(np.float32)),
        depth=torch.tensor(rng.uniform(1, 1e6, n).astype(np.float32)),
        surface_id=torch.tensor(ids),
        width_px=20,
        height_px=20,
        motion=torch.tensor(rng.normal(size=(n, 2)).astype(np.float32)),
        id_to_path={-1: "", 7: "/A/B"},
        metadata={"frame": 12.5, "nested": {"a": [1, 2.25]}},
    )
    back = read_deep_exr(write_deep_exr(tmp_path / "r.exr", buf))
    # Samples at -1 < x < 0 may move to pixel 0 (see the module notes), so compare in a canonical order.

    def canon(b):
        k = np.lexsort((b.film_xy[:, 0].numpy(), b.film_xy[:, 1].numpy()))
        return torch.as_tensor(k)

    ka, kb = canon(buf), canon(back)
    for name in CHANNELS:
        assert torch.equal(getattr(back, name)[kb], getattr(buf, name)[ka]), name
    assert back.id_to_path == {-1: "", 7: "/A/B"}
    assert back.metadata == {"frame": 12.5, "nested": {"a": [1, 2.25]}}


def test_oiiotool_lists_the_channels(tmp_path, traced):
    path = write_deep_exr(tmp_path / "s.exr", traced)
    tool = shutil.which("oiiotool") or str(Path(sys.executable).parent / "oiiotool")
    if not Path(tool).exists():
        pytest.skip("oiiotool not installed")
    out = subprocess.run([tool, "--info", "-v", str(path)], capture_output=True, text=True, check=True).stdout
    assert "deep" in out
    for c in DEEP_CHANNELS:
        assert c in out
    assert "cinelens:lens" in out and "cinelens:id_to_path" in out
    assert "display origin: 0, 0" in out or "full/display origin: 0, 0" in out


def test_errors_are_one_line(tmp_path):
    with pytest.raises(ImageIOError, match="no such file"):
        read_deep_exr(tmp_path / "missing.exr")
    flat = write_exr(tmp_path / "flat.exr", {"R": np.zeros((4, 4), np.float32)})
    with pytest.raises(ImageIOError, match="not a deep image"):
        read_deep_exr(flat)
    import OpenImageIO as oiio

    spec = oiio.ImageSpec(2, 2, 2, oiio.FLOAT)
    spec.channelnames = ("R", "Z")
    spec.deep = True
    dd = oiio.DeepData()
    dd.init(spec)
    p = str(tmp_path / "other.exr")
    out = oiio.ImageOutput.create(p)
    out.open(p, spec)
    out.write_deep_image(dd)
    out.close()
    with pytest.raises(SampleError, match="lacks the channels"):
        read_deep_exr(p)
