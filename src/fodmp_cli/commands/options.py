"""Option types shared by several stage commands, so every stage spells its flags the same way."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

RecipeArg = Annotated[Path, typer.Argument(metavar="RECIPE", help="YAML recipe file", show_default=False)]
JsonFlag = Annotated[bool, typer.Option("--json", help="print one JSON document on stdout")]
QuietFlag = Annotated[bool, typer.Option("--quiet", "-q", help="no progress bars or log lines on stderr")]
ResumeFlag = Annotated[bool, typer.Option("--resume", help="continue from the last complete checkpoint")]
SetFlag = Annotated[
    list[str] | None,
    typer.Option("--set", metavar="KEY.PATH=VALUE", help="override a recipe value (repeatable)"),
]
OverlayFlag = Annotated[
    list[Path] | None,
    typer.Option(
        "--overlay",
        metavar="FILE",
        help="merge this recipe file on top of RECIPE, as if its extends list ended with it (repeatable, in order; "
        "e.g. recipes/overlays/dp.yaml for the Diffusion Policy baseline)",
    ),
]
DeviceFlag = Annotated[str, typer.Option("--device", help="auto, cpu, cuda or cuda:N")]
TrustFlag = Annotated[
    bool,
    typer.Option(
        "--trust-unverified",
        help="accept a model file that carries no digest (one not written by fodmp): you vouch for where it came from",
    ),
]
