"""The harness: training options, training runs (``experiment``), studies (``sweep``:
ablation, few-shot, demo), the metric regression check and shard inspection."""
