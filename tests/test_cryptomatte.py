"""Cryptomatte in frame EXRs: MurmurHash3 ids checked against published vectors, the encoder's
ranks and coverage, and real frames from ``cinelens trace`` and ``shot render`` decoded back."""

from __future__ import annotations

import math

import numpy as np
import pytest
from typer.testing import CliRunner

from cinelens.cli.app import app
from cinelens.errors import ImageReadError
from cinelens.image import read_exr, write_exr
from cinelens.image.cryptomatte import (
    channel_names,
    decode,
    encode,
    float_bits,
    id_bits,
    id_hex,
    layer_key,
    murmurhash3_32,
    name_to_id,
)
from cinelens.image.exr_header import string_attributes
from tests.test_render import FOCUS_PULL, ROOT

POTMESIL = ROOT / "shots" / "potmesil1981.usda"
runner = CliRunner()


def test_murmurhash3_matches_the_published_vectors():
    # SMHasher's MurmurHash3_x86_32 verification values (also what Python's mmh3 returns).
    assert murmurhash3_32(b"") == 0
    assert murmurhash3_32(b"", seed=1) == 0x514E28B7
    assert murmurhash3_32("hello") == 0x248BFA47
    assert murmurhash3_32("Hello, world!", seed=1234) == 0xFAF6CDB3
    assert murmurhash3_32("The quick brown fox jumps over the lazy dog") == 0x2E4FF723
    # The specification's manifest example: {"bunny": "13851a76"}.
    assert id_hex(id_bits("bunny")) == "13851a76"


def test_ids_are_the_reference_implementations_floats():
    # The float ids of the Cryptomatte Nuke plug-in's own test (cryptomatte_utilities_tests.py),
    # names as UTF-8: "hello", "mädchen" (German), "равнина" (Bulgarian).
    for name, value in (
        ("hello", 6.0705627102400005616e-17),
        ("m\u00e4dchen", 6.2361298211599995797e25),
        ("\u0440\u0430\u0432\u043d\u0438\u043d\u0430", -1.3192631212399999468e-25),
    ):
        assert name_to_id(name) == np.float32(value), name


def test_the_exponent_fix_up_keeps_every_id_a_normal_finite_float():
    # Exponent 0 -> 1 and 255 -> 254 (the specification's clamp to [1, 254]); other bits kept.
    assert float_bits(0x00000001) == 0x00800001
    assert float_bits(0x807FFFFF) == 0x80FFFFFF
    assert float_bits(0x7F800000) == 0x7F000000
    assert float_bits(0xFFC00001) == 0xFF400001
    assert float_bits(0x3F800000) == 0x3F800000
    rng = np.random.default_rng(7)
    bits = np.array([float_bits(int(h)) for h in rng.integers(0, 2**32, 4000, dtype=np.uint64)], np.uint32)
    f = bits.view(np.float32)
    assert np.isfinite(f).all() and (np.abs(f) >= np.finfo(np.float32).tiny).all()


def test_layer_names_and_key():
    assert channel_names()[:5] == [
        "CryptoObject00.R",
        "CryptoObject00.G",
        "CryptoObject00.B",
        "CryptoObject00.A",
        "CryptoObject01.R",
    ]
    assert len(channel_names()) == 12  # 6 ranks, 3 layers
    assert layer_key() == f"{murmurhash3_32('CryptoObject'):08x}"[:7] == "3ae39a5"


def _lattice(width, height, sid_of):
    """Corner samples of unsplit pixels: one per lattice point, weight 1 px^2."""
    ys, xs = np.mgrid[0 : height + 1, 0 : width + 1]
    xy = np.stack([xs.ravel(), ys.ravel()], -1).astype(np.float32)
    return xy, np.ones(len(xy), np.float32), np.array([sid_of(x, y) for x, y in xy], np.int64)


def test_coverage_follows_each_samples_film_area():
    # 4 x 2 raster: A left of x = 2, B from x = 2 on, a miss at the lattice point (4, 2).
    xy, w, sid = _lattice(4, 2, lambda x, y: -1 if (x, y) == (4, 2) else (1 if x < 2 else 2))
    c = encode(xy, w, sid, 4, 2, {1: "/World/A", 2: "/World/B"}, ranks=4)
    a, b = name_to_id("/World/A"), name_to_id("/World/B")
    assert c.manifest == {"/World/A": id_hex(id_bits("/World/A")), "/World/B": id_hex(id_bits("/World/B"))}
    # Pixel (0, 0): its four corners are A. Pixel (0, 1) straddles the edge: corners x = 1 (A) and
    # x = 2 (B), half each; equal coverage ranks the smaller id bits first.
    assert c.ids[0, 0, 0] == a and c.coverage[0, 0, 0] == 1.0 and c.coverage[0, 0, 1] == 0
    assert sorted(c.coverage[0, 1, :2].tolist()) == [0.5, 0.5]
    assert set(c.ids[0, 1, :2].tolist()) == {a, b}
    assert c.ids[0, 1, 0].view(np.uint32) < c.ids[0, 1, 1].view(np.uint32)
    # Pixel (1, 3): three corners B, one a miss: B covers 3/4 and nothing else has an id.
    assert c.ids[1, 3, 0] == b and c.coverage[1, 3, 0] == pytest.approx(0.75)
    assert c.ids[1, 3, 1] == 0 and c.coverage[1, 3, 1] == 0
    np.testing.assert_allclose(c.matte("/World/A") + c.matte("/World/B"), c.coverage.sum(-1))


def test_ranks_sort_by_coverage_and_drop_the_smallest():
    # One pixel, four sub-pixel samples of ids 1..4 with areas 0.4, 0.3, 0.2, 0.1 (side < 1/2).
    xy = np.array([[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]], np.float32)
    w = np.array([0.4, 0.3, 0.2, 0.1], np.float32) * 0.25
    c = encode(xy, w, np.array([1, 2, 3, 4]), 1, 1, {k: f"/P{k}" for k in range(1, 5)}, ranks=3)
    assert [c.ids[0, 0, r] for r in range(3)] == [name_to_id(f"/P{k}") for k in (1, 2, 3)]
    np.testing.assert_allclose(c.coverage[0, 0], [0.4, 0.3, 0.2], rtol=1e-6)
    assert list(c.layers()) == [
        "CryptoObject00.R,CryptoObject00.G,CryptoObject00.B,CryptoObject00.A",
        "CryptoObject01.R,CryptoObject01.G,CryptoObject01.B,CryptoObject01.A",
    ]


def _reference_encode(xy, w, sid, width, height, id_to_path, ranks):
    """The plainly correct twin: every sample's square footprint, pixel by pixel, in Python."""
    weight = {}
    total = {}
    for (x, y), a, s in zip(xy.tolist(), w.tolist(), sid.tolist(), strict=True):
        half = math.sqrt(a) / 2
        for i in range(height):
            for j in range(width):
                ov = max(0.0, min(x + half, j + 1) - max(x - half, j)) * max(
                    0.0, min(y + half, i + 1) - max(y - half, i)
                )
                if ov > 0:
                    total[i, j] = total.get((i, j), 0.0) + ov
                    if s >= 0:
                        weight[i, j, s] = weight.get((i, j, s), 0.0) + ov
    ids = np.zeros((height, width, ranks), np.uint32)
    cov = np.zeros((height, width, ranks), np.float32)
    for i in range(height):
        for j in range(width):
            here = [
                (weight[i, j, s] / total[i, j], id_bits(id_to_path[s]))
                for (a, b, s) in weight
                if (a, b) == (i, j)
            ]
            here.sort(key=lambda t: (-t[0], t[1]))
            for r, (c, b) in enumerate(here[:ranks]):
                ids[i, j, r], cov[i, j, r] = b, c
    return ids, cov


@pytest.mark.parametrize("dense", [True, False])
def test_the_encoder_matches_its_plain_twin(monkeypatch, dense):
    import cinelens.image.cryptomatte as cm

    if not dense:
        monkeypatch.setattr(cm, "DENSE_LIMIT", 0)  # the sparse (pixel, id) pair path
    rng = np.random.default_rng(11)
    n, width, height = 300, 6, 5
    xy = np.stack([rng.uniform(-1, width + 1, n), rng.uniform(-1, height + 1, n)], -1).astype(np.float32)
    w = rng.uniform(0.01, 1.7, n).astype(np.float32)  # squares up to 1.3 px: three columns
    sid = rng.choice([-1, 3, 8, 21, 40, 77], n)
    names = {k: f"/World/S{k}" for k in (3, 8, 21, 40, 77)}
    c = encode(xy, w, sid, width, height, names, ranks=3)
    ids, cov = _reference_encode(xy, w, sid, width, height, names, 3)
    np.testing.assert_allclose(c.coverage, cov, atol=2e-6)
    assert np.array_equal(c.ids.view(np.uint32)[cov > 1e-5], ids[cov > 1e-5])


def test_a_frame_of_misses_or_no_samples_has_empty_ranks():
    xy, w, sid = _lattice(3, 2, lambda x, y: -1)
    for args in ((xy, w, sid), (xy[:0], w[:0], sid[:0])):
        c = encode(*args, 3, 2, {5: "/World/Unseen"})
        assert c.ids.shape == (2, 3, 6) and not c.ids.view(np.uint32).any() and not c.coverage.any()
        assert c.manifest == {"/World/Unseen": id_hex(id_bits("/World/Unseen"))}


def test_the_memory_budget_is_checked_before_encoding():
    from cinelens.budget import BudgetError, memory_limit

    xy, w, sid = _lattice(64, 64, lambda x, y: 1)
    with memory_limit(1 << 16), pytest.raises(BudgetError, match=r"frame 7: the Cryptomatte would need"):
        encode(xy, w, sid, 64, 64, {1: "/A"}, where="frame 7")


def test_decode_refuses_another_hash(tmp_path):
    xy, w, sid = _lattice(2, 2, lambda x, y: 1)
    c = encode(xy, w, sid, 2, 2, {1: "/A"})
    header = c.header()
    header[f"cryptomatte/{layer_key()}/hash"] = "md5"
    p = write_exr(tmp_path / "c.exr", c.layers(), string_attributes(header))
    with pytest.raises(ImageReadError, match=r"hash is 'md5', expected 'MurmurHash3_32'"):
        decode(p)
    with pytest.raises(ImageReadError, match="no Cryptomatte named 'CryptoMaterial'"):
        decode(p, layer="CryptoMaterial")


def _check_frame(path, *, coverage_sum_is_alpha: bool):
    img = read_exr(path)
    crypto = decode(path)
    id_to_path = img.metadata["id_to_path"]
    # The manifest decodes and names the shot's surfaces, each with MurmurHash3 of its prim path.
    assert set(crypto.manifest) == set(id_to_path.values())
    for name, hexid in crypto.manifest.items():
        assert hexid == f"{float_bits(murmurhash3_32(name.encode('utf-8'))):08x}"
    # Every id in the layers is in the manifest (or 0 where a rank is empty).
    known = {int(h, 16) for h in crypto.manifest.values()} | {0}
    assert set(np.unique(crypto.ids.view(np.uint32)).tolist()) <= known
    assert crypto.ranks == 6
    # Rank 0 is the surface the id channel names (the pin-hole AOV) almost everywhere: they can
    # differ only where a pixel is shared.
    by_bits = {int(h, 16): n for n, h in crypto.manifest.items()}
    rank0 = np.vectorize(lambda b: by_bits.get(int(b), ""))(crypto.ids[..., 0].view(np.uint32))
    aov = np.vectorize(lambda i: id_to_path.get(str(int(i)), ""))(img.channel("id"))
    assert (rank0 == aov).mean() > 0.97
    total = crypto.coverage.sum(-1)
    assert img.channel("id").min() >= 0  # opaque: every pixel sees a surface
    if coverage_sum_is_alpha:
        np.testing.assert_allclose(total, img.channel("A"), atol=1e-4)
    else:
        np.testing.assert_allclose(total, 1.0, atol=1e-4)
    # The mattes of all surfaces add up to the coverage.
    np.testing.assert_allclose(sum(crypto.matte(n) for n in crypto.manifest), total, atol=1e-5)
    return img, crypto


def test_trace_frame_cryptomatte_decodes_and_covers_alpha(tmp_path):
    r = runner.invoke(
        app,
        ["trace", str(POTMESIL), "--frame", "12", "--scale", "0.125", "-o", str(tmp_path), "--no-samples"],
    )
    assert r.exit_code == 0, r.output
    img, crypto = _check_frame(tmp_path / "potmesil1981.0012.exr", coverage_sum_is_alpha=True)
    names = {n.rsplit("/", 1)[-1] for n in crypto.manifest}
    assert {"BrownSphere", "Cube", "Background"} <= names
    sphere = crypto.matte("/World/Geo/BrownSphere")
    assert 0.02 < float(sphere.mean()) < 0.5 and sphere.max() == 1.0
    edge = (sphere > 0) & (sphere < 1)
    assert edge.any(), "antialiased matte edges"


def test_shot_render_frame_cryptomatte_is_the_pinhole_coverage(tmp_path):
    r = runner.invoke(
        app,
        ["shot", "render", str(FOCUS_PULL), "-o", str(tmp_path), "--frames", "1", "--resolution", "24x24"],
    )
    assert r.exit_code == 0, r.output
    img, crypto = _check_frame(tmp_path / "focus_pull.0001.exr", coverage_sum_is_alpha=False)
    assert math.isclose(float(crypto.matte("/World/Geo/Background").max()), 1.0)
