"""Traj-LLM (Lan et al.): sparse context encoding, LLM with Q/K LoRA, Mamba lane awareness, Laplace decoder."""
