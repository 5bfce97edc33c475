"""``cinelens filter distort``: Brown–Conrady lens distortion, ST-map export and cos⁴ vignetting."""

from __future__ import annotations

from pathlib import Path

import typer

from cinelens.cli._common import (
    json_option,
    parse_choice,
    parse_number,
    parse_number_list,
    print_result,
    quiet_option,
)
from cinelens.cli.filter import check_output, filter_app, read_input, to_tensor, torch_device, write_output
from cinelens.errors import OptionError


@filter_app.command("distort")
def distort(
    input: Path = typer.Argument(..., help="Scene-linear EXR."),
    output: Path = typer.Option(..., "-o", "--output", help="Output EXR (every channel warped)."),
    k1: str = typer.Option("0", "--k1", help="Radial coefficient k1 (< 0 barrel, > 0 pincushion)."),
    k2: str = typer.Option("0", "--k2", help="Radial coefficient k2."),
    k3: str = typer.Option("0", "--k3", help="Radial coefficient k3."),
    p1: str = typer.Option("0", "--p1", help="Tangential coefficient p1."),
    p2: str = typer.Option("0", "--p2", help="Tangential coefficient p2."),
    undistort: bool = typer.Option(False, "--undistort", help="Remove the distortion instead of adding it."),
    focal_px: str = typer.Option(
        None,
        "--focal-px",
        help="Focal length in px for the normalisation "
        "(default: half the image diagonal, r = 1 at the corners).",
    ),
    centre: str = typer.Option(
        None, "--centre", help="Principal point X,Y in px (default: the image centre)."
    ),
    filter_: str = typer.Option("bicubic", "--filter", help="Resampling: bicubic, bilinear or nearest."),
    supersample: str = typer.Option("auto", "--supersample", help="Samples per pixel side: auto or 1..8."),
    st_map_path: Path = typer.Option(
        None, "--st-map", help="Also write the warp as an ST map EXR (R=u, G=v)."
    ),
    vignette: bool = typer.Option(False, "--vignette", help="Also apply natural cos^4 vignetting."),
    focal_length: str = typer.Option("50", "--focal-length", help="Focal length, mm (for --vignette)."),
    gate_width: str = typer.Option("36", "--gate-width", help="Film gate width, mm (for --vignette)."),
    rgb_channels: str = typer.Option(
        "R,G,B",
        "--rgb-channels",
        help="Colour channels, premultiplied (they and A: --filter; the others nearest).",
    ),
    device: str = typer.Option("cpu", "--device", help="torch device: cpu, cuda or cuda:N."),
    as_json: bool = json_option(),
    quiet: bool = quiet_option(),
) -> None:
    """Brown–Conrady lens distortion (or undistortion), ST-map export, cos^4 vignetting.

    Premultiplied RGB and A are warped together (one map, filter and clamp): A moves with the image.
    """
    import numpy as np

    from cinelens.filters.distortion import (
        FILTERS,
        BrownConrady,
        st_map,
        warp_image,
    )
    from cinelens.filters.distortion import vignette as apply_vignette

    model = BrownConrady(
        *(
            parse_number(f"--{n}", v, positive=False)
            for n, v in (("k1", k1), ("k2", k2), ("k3", k3), ("p1", p1), ("p2", p2))
        )
    )
    fpx = parse_number("--focal-px", focal_px) if focal_px is not None else None
    cpx = None
    if centre is not None:
        c = parse_number_list("--centre", centre, positive=False)
        if len(c) != 2:
            raise OptionError("--centre", centre, "two numbers X,Y in pixels")
        cpx = (c[0], c[1])
    flt = parse_choice("--filter", filter_, FILTERS)
    ss: int | str = "auto"
    if str(supersample).strip().lower() != "auto":
        try:
            ss = int(supersample)
        except ValueError:
            raise OptionError("--supersample", supersample, "auto or a number 1..8") from None
        if not 1 <= ss <= 8:
            raise OptionError("--supersample", supersample, "auto or a number 1..8")
    fl = parse_number("--focal-length", focal_length)
    gw = parse_number("--gate-width", gate_width)
    check_output(output, [input])
    if st_map_path is not None:
        check_output(st_map_path, [input, output])
    dev = torch_device(device)
    img, idx = read_input(input, rgb_channels)
    direction = "undistort" if undistort else "distort"
    # premultiplied colour and its alpha move together: one map, one filter, one anti-ringing clamp
    alpha = [i for i in (img.alpha_index,) if i is not None and i not in idx]
    out = img.pixels.copy()
    kw = {"focal_px": fpx, "centre_px": cpx}
    warped = warp_image(
        to_tensor(img.pixels, idx + alpha, dev), model, direction, filter=flt, supersample=ss, **kw
    )
    if alpha:  # coverage stays in [0, 1] (bilinear weights may sum to 1 + 1 ulp)
        warped[:, 3].clamp_(0.0, 1.0)
    rgb = warped[:, :3]
    if vignette:  # light falls off towards the corners; coverage does not
        rgb = apply_vignette(rgb, focal_length_mm=fl, filmback_width_mm=gw, centre_px=cpx)
    out[..., idx] = rgb[0].permute(1, 2, 0).cpu().numpy()
    if alpha:
        out[..., alpha] = warped[0, 3:].permute(1, 2, 0).cpu().numpy()
    rest = [i for i in range(len(img.channels)) if i not in idx and i not in alpha]
    if rest:  # depth, ids, motion...: nearest, so no value is invented between two surfaces
        other = to_tensor(img.pixels, rest, dev)
        out[..., rest] = (
            warp_image(other, model, direction, filter="nearest", supersample=1, **kw)[0]
            .permute(1, 2, 0)
            .cpu()
            .numpy()
        )
    meta = {
        "filter": direction,
        "distortion": {
            "k1": model.k1,
            "k2": model.k2,
            "k3": model.k3,
            "p1": model.p1,
            "p2": model.p2,
            "focal_px": fpx,
            "vignette": vignette,
        },
    }
    write_output(output, img, out, meta)
    coeffs = ", ".join(f"{n}={getattr(model, n):g}" for n in ("k1", "k2", "k3", "p1", "p2"))
    msg = f"{output}: {direction}ed ({coeffs})"
    if st_map_path is not None:
        from cinelens.image import write_exr

        st = st_map(img.height, img.width, model, direction, device=dev, **kw).cpu().numpy()
        st = np.nan_to_num(st, nan=-1.0)  # no source: outside [0, 1], an STMap reads black there
        zeros = np.zeros(st.shape[:2], dtype=np.float32)
        write_exr(
            st_map_path, {"R,G": st, "B": zeros}, {"st_map": {"direction": direction, **meta["distortion"]}}
        )
        msg += f"; ST map {st_map_path}"
    outputs = {"image": output, **({"st_map": st_map_path} if st_map_path is not None else {})}
    result = {"command": "filter distort", "input": input, "outputs": outputs, **meta}
    print_result(as_json, msg, result, quiet)
