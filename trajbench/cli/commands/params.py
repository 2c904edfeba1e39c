"""`trajbench params`: trainable / total parameters of every Traj-LLM variant.

Builds the architecture only (no data, no training, no backbone weights: the frozen
backbone is counted from its config.json, :mod:`.params_count`) and compares with the
paper's Table III (7.72M full, 5.01M w/o Lane, 1.69M w/o LLM). For ``--backbone gpt2``
without local weights the GPT-2 small architecture is counted instead (labelled so);
nothing is ever downloaded. Parameter counts do not depend on weight values.
"""

from __future__ import annotations

import dataclasses
import json
from typing import TYPE_CHECKING, Any

import typer
from rich.console import Console
from rich.table import Table

from trajbench.core.errors import ConfigError, WeightsUnavailableError
from trajllm.config import VARIANTS as VARIANT_NAMES
from trajllm.presets import PRESET_NAMES

if TYPE_CHECKING:  # the model imports torch: load it only when a command runs
    from trajllm.config import TrajLLMConfig

PAPER_TRAINABLE_M = {"full": 7.72, "no_lane": 5.01, "no_llm": 1.69}


def module_breakdown(model: Any) -> dict[str, int]:
    """Trainable parameters per top-level module (LoRA counted apart from projections)."""
    parts: dict[str, int] = {}
    for name, parameter in model.named_parameters():
        if not parameter.requires_grad:
            continue
        top = name.split(".")[0]
        if top == "interaction":
            top = "lora" if ".lora_" in name else "llm_projections"
        parts[top] = parts.get(top, 0) + parameter.numel()
    return parts


def count_variants(config: TrajLLMConfig) -> tuple[list[dict[str, Any]], str]:
    """One row per variant: trainable, total, per-module trainable; and the backbone label.

    The backbone is counted from its config.json (:mod:`.params_count`: no weights, no
    ``transformers``). A ``gpt2`` backbone whose files are not on this machine is
    replaced by the GPT-2 small architecture (labelled "counting only").
    """
    from trajbench.cli.commands.params_count import backbone_config, counting_model
    from trajllm.config import VARIANTS, with_variant
    from trajllm.model import backbone_label, count_parameters, count_trainable_parameters

    label_note = ""
    try:
        backbone_config(config)
    except WeightsUnavailableError:
        if config.backbone_path:
            raise  # an explicit path that holds no weights is the user's error to see
        config = dataclasses.replace(
            config,
            backbone="random-gpt2",
            random_gpt2_layers=12,
            random_gpt2_width=768,
            random_gpt2_heads=12,
        )
        label_note = " - GPT-2 weights not on this machine: GPT-2 small architecture, counting only"
    rows = []
    for variant in VARIANTS:
        cfg = with_variant(config, variant)
        model = counting_model(cfg)
        rows.append(
            {
                "variant": variant,
                "name": cfg.name,
                "trainable": count_trainable_parameters(model),
                "total": count_parameters(model),
                "modules": module_breakdown(model),
                "backbone": backbone_label(cfg),
                "paper_trainable_M": PAPER_TRAINABLE_M.get(variant),
            }
        )
        del model
    return rows, backbone_label(config) + label_note


def register(app: typer.Typer) -> None:
    @app.command(
        "params",
        help=f"Count trainable and total parameters for {', '.join(VARIANT_NAMES)}.",
    )
    def params(
        preset_name: str = typer.Option(
            "paper", "--preset", help=f"one of {', '.join(PRESET_NAMES)}"
        ),
        k: int = typer.Option(
            5, "--k", help="number of modes K (top_c follows: 2 for K<=5, else 4)"
        ),
        backbone: str | None = typer.Option(None, "--backbone", help="gpt2 | minilm | random-gpt2"),
        backbone_path: str | None = typer.Option(
            None, "--backbone-path", help="local GPT-2 directory"
        ),
        backbone_layers: int | None = typer.Option(
            None, "--backbone-layers", help="use the first n blocks"
        ),
        lane_scan: str | None = typer.Option(
            None, "--lane-scan", help="concat (default) | per_step | shared"
        ),
        as_json: bool = typer.Option(False, "--json", help="print JSON instead of a table"),
    ) -> None:
        """Count trainable and total parameters for each variant (the help names them)."""
        if k < 1:
            raise ConfigError(f"--k must be >= 1, got {k}")
        from trajllm.presets import preset

        config = preset(
            preset_name,
            num_modes=k,
            backbone=backbone,
            backbone_path=backbone_path,
            backbone_layers=backbone_layers,
            lane_scan=lane_scan,
        )
        rows, label = count_variants(config)
        if as_json:
            typer.echo(
                json.dumps(
                    {
                        "preset": preset_name,
                        "k": k,
                        "backbone": label,
                        "lane_scan": config.lane_scan,
                        "variants": rows,
                    },
                    indent=2,
                )
            )
            return
        table = Table(title=f"Traj-LLM parameters (preset {preset_name}, K={k})")
        for column in ("variant", "trainable", "total", "paper trainable", "trainable by module"):
            table.add_column(
                column, justify="left" if column in ("variant", "trainable by module") else "right"
            )
        for row in rows:
            paper = row["paper_trainable_M"]
            modules = ", ".join(
                f"{name} {count / 1e6:.3f}M" for name, count in row["modules"].items()
            )
            table.add_row(
                row["name"],
                f"{row['trainable'] / 1e6:.3f}M",
                f"{row['total'] / 1e6:.2f}M",
                "-" if paper is None else f"{paper:.2f}M",
                modules,
            )
        console = Console()
        console.print(table)
        console.print(f"backbone: {label}; lane scan: {config.lane_scan}", highlight=False)
        console.print(
            "Paper (Table III) reports trainable parameters only; its three numbers are not "
            "additive (w/o LLM 1.69M is smaller than the 2.71M that w/o Lane removes), so no "
            "one architecture reproduces all three. Frozen backbone weights count in 'total' only.",
            highlight=False,
        )
