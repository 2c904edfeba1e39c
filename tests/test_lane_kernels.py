"""The lane module's selective-scan kernels give the same outputs on the same weights.

``LaneAwareModule.set_scan_kernel`` picks the scan: ``auto`` (CPU: the sequential
``linear_recurrence``; CUDA: ``mamba_ssm``'s fused kernel when it imports, else mambapy's
parallel scan), ``mambapy`` or ``mamba_ssm``. Every kernel runs the same parameters, so
lane logits and gradients agree to float round-off: ``CPU_TOLERANCE`` (1e-5, the
speed-equivalence tests' bound) between two float32 CPU scans, ``CUDA_TOLERANCE`` (1e-4)
between mamba_ssm's fused kernel (its own exp / softplus and summation order, TF32 off)
and mambapy's scan. The CUDA comparison needs a GPU and mamba_ssm and skips, saying
which is missing, elsewhere.
"""

from __future__ import annotations

from typing import Any

import pytest
import torch

from trajllm import preset
from trajllm.lane import SCAN_KERNELS, LaneAwareModule, MambaLayer, _mamba_ssm_available

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CPU_TOLERANCE = 1e-5
CUDA_TOLERANCE = 1e-4


def _module(layers: int, device: str = "cpu") -> LaneAwareModule:
    torch.manual_seed(3)
    return LaneAwareModule(preset("tiny", mamba_layers=layers)).to(device)


def _inputs(device: str = "cpu") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """4 samples, 9 lane slots: one sample without lanes, one with a padded slot between
    valid ones, the last slot padding everywhere (so the scan is trimmed to 8)."""
    g = torch.Generator().manual_seed(5)
    d = preset("tiny").hidden
    target = torch.randn(4, d, generator=g)
    lanes = torch.randn(4, 9, d, generator=g)
    mask = torch.ones(4, 9, dtype=torch.bool)
    mask[:, -1] = False
    mask[1] = False
    mask[2, 3] = False
    mask[3, 5:] = False
    return target.to(device), lanes.to(device), mask.to(device)


def _run(module: LaneAwareModule, device: str = "cpu") -> dict[str, torch.Tensor]:
    """Lane logits (valid lanes), candidate probabilities and the gradients of a fixed
    weighting of the logits w.r.t. every parameter and both inputs."""
    target, lanes, mask = _inputs(device)
    target.requires_grad_(True)
    lanes.requires_grad_(True)
    module.zero_grad(set_to_none=True)
    logits, _, cand_prob, _ = module(target, lanes, mask)
    valid = torch.where(mask[:, None], logits, torch.zeros_like(logits))
    weights = torch.linspace(-1.0, 1.0, valid.numel(), device=device).view_as(valid)
    (valid * weights).sum().backward()
    out = {"logits": valid.detach(), "cand_prob": cand_prob.detach()}
    out["grad.target"], out["grad.lanes"] = target.grad, lanes.grad  # type: ignore[assignment]
    for name, p in module.named_parameters():
        assert p.grad is not None, name
        out[f"grad.{name}"] = p.grad.clone()
    return out


def _assert_close(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor], tol: float) -> None:
    assert a.keys() == b.keys()
    for name in a:
        torch.testing.assert_close(a[name], b[name], rtol=tol, atol=tol, msg=name)


def _scans(module: LaneAwareModule) -> list[Any]:
    return [layer.block for layer in module.layers if isinstance(layer, MambaLayer)]


@pytest.mark.parametrize("layers", [1, 2])
def test_forced_mambapy_scan_equals_the_default_on_cpu(layers: int) -> None:
    """On CPU the default is the sequential recurrence; ``mambapy`` forces mambapy's
    parallel scan (on the same trimmed lanes). Same outputs and gradients; back to
    ``auto`` gives the default's numbers bit for bit."""
    module = _module(layers)
    default = _run(module)
    module.set_scan_kernel("mambapy")
    assert module.scan_kernel == "mambapy"
    assert all(block.parallel_scan for block in _scans(module))
    forced = _run(module)
    _assert_close(forced, default, CPU_TOLERANCE)
    assert any(not torch.equal(forced[k], default[k]) for k in default)  # another scan ran
    module.set_scan_kernel("auto")
    assert not any(block.parallel_scan for block in _scans(module))
    again = _run(module)
    for name in default:
        assert torch.equal(again[name], default[name]), name


def test_the_reference_path_keeps_a_forced_kernel() -> None:
    module = _module(1)
    module.set_scan_kernel("mambapy")
    module.set_reference_path(True)
    module.set_reference_path(False)
    assert all(block.parallel_scan for block in _scans(module))  # still mambapy's scan


def test_unknown_or_unavailable_kernels_are_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    module = _module(1)
    assert SCAN_KERNELS == ("auto", "mambapy", "mamba_ssm")
    with pytest.raises(ValueError, match="unknown scan kernel 'fast'"):
        module.set_scan_kernel("fast")
    import trajllm.lane as lane

    monkeypatch.setattr(lane, "_mamba_ssm_available", lambda: False)
    with pytest.raises(RuntimeError, match="mamba_ssm does not import"):
        module.set_scan_kernel("mamba_ssm")
    assert module.scan_kernel == "auto"  # unchanged by the refusal
    # forced but handed a CPU tensor: an error, never the CPU scan in its place
    monkeypatch.setattr(lane, "_mamba_ssm_available", lambda: True)
    module.set_scan_kernel("mamba_ssm")
    target, lanes, mask = _inputs()
    with pytest.raises(RuntimeError, match="float32 CUDA tensors only"):
        module(target, lanes, mask)


def _cuda_skip_reason() -> str | None:
    if not torch.cuda.is_available():
        return "no CUDA device: the mamba_ssm kernel runs on CUDA only"
    if not _mamba_ssm_available():
        return "mamba_ssm is not installed (or not built for this CUDA): nothing to compare"
    return None


@pytest.mark.skipif(_cuda_skip_reason() is not None, reason=str(_cuda_skip_reason()))
@pytest.mark.parametrize("layers", [1, 2])
def test_mamba_ssm_kernel_equals_mambapy_on_cuda(layers: int) -> None:
    """Same weights on CUDA: mamba_ssm's fused selective scan against mambapy's parallel
    scan; lane logits, candidate probabilities and every gradient within CUDA_TOLERANCE."""
    matmul_tf32 = torch.backends.cuda.matmul.allow_tf32
    cudnn_tf32 = torch.backends.cudnn.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = False
    try:
        module = _module(layers, "cuda")
        module.set_scan_kernel("mamba_ssm")
        fused = _run(module, "cuda")
        assert all(block.config.use_cuda for block in _scans(module))  # the kernel ran
        module.set_scan_kernel("mambapy")
        reference = _run(module, "cuda")
        assert not any(block.config.use_cuda for block in _scans(module))
        _assert_close(fused, reference, CUDA_TOLERANCE)
        module.set_scan_kernel("auto")  # auto on CUDA with mamba_ssm importable: the kernel
        _assert_close(_run(module, "cuda"), fused, CUDA_TOLERANCE)
        assert all(block.config.use_cuda for block in _scans(module))
    finally:
        torch.backends.cuda.matmul.allow_tf32 = matmul_tf32
        torch.backends.cudnn.allow_tf32 = cudnn_tf32
