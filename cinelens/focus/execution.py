"""How the focus stage runs on a device: the convolution's cost model, chunk sizes, layouts and precision.

Everything in the splat that depends on the machine rather than on the image asks an
:class:`ExecutionPolicy` (:func:`policy_for` a device): which convolution is cheaper per tile (direct or
FFT), how many samples a per-sample pass takes at a time, when an FFT transforms its channels one at a
time, when a table's impulse region is cut into clusters, the memory layout of direct convolutions and
the FFTs' precision. The results do not depend on the choices (the convolutions are exact either way, to
rounding); only the cost does.

The CPU policy is calibrated per CPU thread on the development machines (the figures of :data:`CPU_POLICY`);
the CUDA policy is a first guess (a GPU's FFTs and convolutions cost far less per element and much more per
launch), to be calibrated where a GPU is lent. The torch thread count stays the user's
(``FocusOptions.threads``, CPU only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class ExecutionPolicy:
    """A device's execution choices for the splat.

    Attributes
    ----------
    device_type : str
        ``"cpu"`` or ``"cuda"``.
    fft_s_per_nlogn : float
        Seconds per transformed channel per ``n log2 n`` of an FFT of ``n`` px (cost model).
    direct_s_per_mac : float
        Seconds per multiply-add of a direct convolution (cost model).
    direct_min_taps : int
        Taps a direct convolution costs at least per output px and channel (the passes over memory).
    tile_overhead_s : float
        Seconds a convolution tile costs beyond its arithmetic (Python, slicing, the table's spectra).
    fold_passes : float
        Passes over a table's impulse region that folding one box phase's plane into the cell phases
        costs (its shifted adds), in the FFT cost model's units per px.
    fold_units_per_impulse : float
        What folding one box impulse into the cell phases as it is scattered costs (its four cell
        impulses), in the FFT cost model's units (channel ``n log2 n``).
    fft_transforms_per_phase : float
        Transforms of a table's region one more convolved phase costs (its channels, forward and back).
    chunk_samples : int
        Samples a per-sample pass handles at a time (bounds its temporaries).
    fft_split_px : int
        FFTs larger than this (px) transform their six channels one at a time.
    cluster_min_px : int
        Tables whose impulse region is smaller than this (px) are convolved whole.
    cluster_block_px : int
        Side of the blocks the cluster search looks for empty rows and columns in, px.
    channels_last : bool
        Lay direct convolutions out channels-last (where CPU convolutions vectorise over channels).
    depthwise_mono : bool
        Convolve a mono table directly as one depthwise convolution per (base channel, phase) summed over
        the phases (faster than the dense convolution on a CPU at these channel counts).
    fft_dtype : torch.dtype
        Real dtype of the FFTs. float32 (4-9 times faster than float64 on a CPU at these sizes) keeps every
        pixel of the accumulation within ~1e-7 of its tile's largest value; the exact zeros where nothing
        reaches come from the occupancy channels, not from the precision (:func:`~.convolution.fft_tile`).
    """

    device_type: str
    fft_s_per_nlogn: float
    direct_s_per_mac: float
    direct_min_taps: int = 100
    tile_overhead_s: float = 1e-3
    fold_passes: float = 25.0
    fold_units_per_impulse: float = 40.0
    fft_transforms_per_phase: float = 6.0
    chunk_samples: int = 1 << 20
    fft_split_px: int = 1 << 20
    cluster_min_px: int = 128 * 128
    cluster_block_px: int = 16
    channels_last: bool = True
    depthwise_mono: bool = True
    fft_dtype: torch.dtype = torch.float32

    def fft_cost(self, size_px: int, channels: int) -> float:
        """Seconds, roughly, for ``channels`` FFTs (forward or inverse) of ``size_px`` px each."""
        return self.fft_s_per_nlogn * channels * size_px * math.log2(max(size_px, 2))

    def direct_cost(self, out_px: int, taps: int, base: int, phases: int, channels: int) -> float:
        """Seconds, roughly, for a direct convolution of ``taps`` taps onto ``out_px`` px, for ``base``
        base channels, ``phases`` table phases and ``channels`` PSF channels."""
        return (
            self.direct_s_per_mac * float(out_px * max(taps, self.direct_min_taps)) * base * phases * channels
        )

    def fold_choice(
        self, box_impulses: int, box_phases: int, saved_phases: int, h: int, w: int, fft_px: int
    ) -> str:
        """How a table whose impulses fall on ``saved_phases`` more phases than its cell phases (its
        ``box_phases`` box phases, at most ``box_impulses`` impulses of them, on an ``h x w`` px region)
        is cheapest made: ``"none"`` (the box phases convolved, by FFTs of ``fft_px`` px), ``"planes"``
        (their planes folded into the cell phases' by shifted adds) or ``"impulses"`` (each box impulse
        scattered as the cell impulses it covers). All three in the FFT model's units (their time per unit
        cancels)."""
        a = fft_px
        costs = {
            "none": saved_phases * self.fft_transforms_per_phase * a * math.log2(max(a, 2)),
            "planes": box_phases * self.fold_passes * h * w,
            "impulses": box_impulses * self.fold_units_per_impulse,
        }
        return min(costs, key=costs.get)


#: The CPU policy: ~1e-9 s per channel per n log2 n, ~7e-11 s per multiply-add on one CPU thread.
CPU_POLICY = ExecutionPolicy(device_type="cpu", fft_s_per_nlogn=1.0e-9, direct_s_per_mac=7e-11)

#: The CUDA policy: a first guess, not yet calibrated (no GPU on the development machines). Kernel launches
#: dominate small work, so tiles cost more beyond their arithmetic and chunks are larger; the layout
#: tricks that help a CPU's convolutions are off.
CUDA_POLICY = ExecutionPolicy(
    device_type="cuda",
    fft_s_per_nlogn=2.0e-12,
    direct_s_per_mac=2e-13,
    tile_overhead_s=5e-5,
    chunk_samples=1 << 22,
    fft_split_px=1 << 24,
    channels_last=False,
    depthwise_mono=False,
)

POLICIES = {"cpu": CPU_POLICY, "cuda": CUDA_POLICY}


def policy_for(device: torch.device | str | None) -> ExecutionPolicy:
    """The execution policy of ``device`` (the CPU's for any device type without one of its own)."""
    kind = torch.device(device).type if device is not None else "cpu"
    return POLICIES.get(kind, CPU_POLICY)
