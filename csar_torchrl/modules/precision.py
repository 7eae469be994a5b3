"""Compute precision: bf16 detection, and a frozen inference copy of a network for acting.

Mixed precision here means: the network the optimizer and the consensus mixer see (the *master*)
stays float32; only the arithmetic runs in bfloat16. Training does that with
``torch.autocast``; acting uses an :class:`InferenceCopy`, a second copy of the network in eval
mode with BatchNorm folded into the preceding convolution, cast once to the compute dtype and
stored channels_last, which is refreshed from the master whenever (and only when) one of the
master's tensors changed (an optimizer step, a consensus mix, BatchNorm statistics updated by a
training forward, ``load_state_dict``). Change is detected from the tensors' version counters
and storage pointers, so the copy cannot go stale whoever changed the master.

bf16 only pays on hardware with bf16 arithmetic: Intel AMX / AVX512-BF16 CPUs and NVIDIA GPUs of
compute capability 8.0 or newer. Elsewhere (e.g. an AVX512 CPU without the BF16 extension)
oneDNN emulates it and it is *slower* than float32; :func:`resolve_precision` with ``"auto"``
picks bf16 only where it is native.
"""

from __future__ import annotations

import copy
import functools
import logging
from collections.abc import Iterator

import torch
from torch import nn

__all__ = [
    "PRECISIONS",
    "InferenceCopy",
    "bf16_support",
    "compute_dtype",
    "resolve_precision",
]

PRECISIONS = ("fp32", "bf16", "auto")
_CPU_BF16_FLAGS = ("amx_bf16", "avx512_bf16")
_log = logging.getLogger(__name__)


@functools.lru_cache(maxsize=1)
def _cpu_flags() -> frozenset[str]:
    """The CPU feature flags of ``/proc/cpuinfo`` (empty where there is none)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return frozenset(line.partition(":")[2].split())
    except OSError:
        pass
    return frozenset()


def bf16_support(device: str | torch.device = "cpu") -> tuple[bool, str]:
    """Whether ``device`` does bfloat16 arithmetic natively (so bf16 compute is faster).

    CPU: the ``amx_bf16`` or ``avx512_bf16`` flag in ``/proc/cpuinfo``
    (``torch.backends.cpu.get_cpu_capability()`` says ``"AVX512"`` with or without them, and
    oneDNN accepts bf16 on any AVX512 CPU by emulating it). CUDA:
    ``torch.cuda.is_bf16_supported(including_emulation=False)`` (compute capability >= 8.0).

    Returns:
        ``(native, reason)``, the reason a sentence for the log.

    Examples:
        >>> from csar_torchrl.modules import bf16_support
        >>> native, reason = bf16_support("cpu")
        >>> isinstance(native, bool) and reason.startswith("CPU")
        True
    """
    device = torch.device(device)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            return False, "CUDA is not available"
        name = torch.cuda.get_device_name(device)
        major, minor = torch.cuda.get_device_capability(device)
        native = bool(torch.cuda.is_bf16_supported(including_emulation=False))
        return native, f"GPU {name} (compute capability {major}.{minor}) " + (
            "has native bf16" if native else "has no native bf16 (needs >= 8.0)")
    if device.type == "cpu":
        found = sorted(set(_CPU_BF16_FLAGS) & _cpu_flags())
        capability = torch.backends.cpu.get_cpu_capability()
        if found:
            return True, f"CPU ({capability}) has {', '.join(found)}"
        return False, (f"CPU ({capability}) has neither {' nor '.join(_CPU_BF16_FLAGS)}: bf16 "
                       "would be emulated and slower than fp32")
    return False, f"no bf16 check for device type {device.type!r}"


def resolve_precision(precision: str, device: str | torch.device = "cpu", *,
                      log: bool = True) -> str:
    """``"fp32"`` or ``"bf16"`` for a requested precision; ``"auto"`` asks :func:`bf16_support`.

    ``"auto"`` logs (INFO, logger ``csar_torchrl.modules.precision``) which one it picked and why,
    unless ``log=False``. A run resolves it once and hands the result to its agents, so the line
    appears once per run.

    Raises:
        ValueError: ``precision`` is not one of :data:`PRECISIONS`.

    Examples:
        >>> from csar_torchrl.modules import resolve_precision
        >>> resolve_precision("bf16", "cpu")
        'bf16'
        >>> resolve_precision("auto", "cpu") in ("fp32", "bf16")
        True
    """
    if precision not in PRECISIONS:
        raise ValueError(
            f"precision must be one of {PRECISIONS}, got {precision!r}; 'auto' picks bf16 where "
            "the CPU (AMX / AVX512-BF16) or GPU (compute capability >= 8.0) has it natively."
        )
    if precision != "auto":
        return precision
    native, reason = bf16_support(device)
    picked = "bf16" if native else "fp32"
    if log:
        _log.info("precision='auto' on %s: %s -> %s", torch.device(device), reason, picked)
    return picked


def compute_dtype(precision: str) -> torch.dtype:
    """``torch.bfloat16`` for ``"bf16"``, ``torch.float32`` for ``"fp32"``."""
    if precision == "bf16":
        return torch.bfloat16
    if precision == "fp32":
        return torch.float32
    raise ValueError(f"compute_dtype takes a resolved precision 'fp32' or 'bf16', got "
                     f"{precision!r}; call resolve_precision() first.")


def _conv_bn_pairs(module: nn.Module, prefix: str = "") -> Iterator[tuple[str, str, str]]:
    """``(parent, conv, bn)`` names of every Conv2d directly followed by a BatchNorm2d.

    Only where the forward order is known: consecutive children of an ``nn.Sequential``, and
    the ``(conv1, bn1)``, ``(conv2, bn2)`` pairs of torchvision's ``BasicBlock`` / ``Bottleneck``.
    """
    names: list[tuple[str, str]] = []
    if isinstance(module, nn.Sequential):
        kids = list(module.named_children())
        names = [(a, b) for (a, ma), (b, mb) in zip(kids, kids[1:], strict=False)
                 if isinstance(ma, nn.Conv2d) and isinstance(mb, nn.BatchNorm2d)]
    elif type(module).__name__ in ("BasicBlock", "Bottleneck") and type(module).__module__ == (
            "torchvision.models.resnet"):
        names = [(f"conv{k}", f"bn{k}") for k in (1, 2, 3) if hasattr(module, f"bn{k}")]
    for conv, bn in names:
        if (isinstance(getattr(module, conv), nn.Conv2d)
                and isinstance(getattr(module, bn), nn.BatchNorm2d)
                and getattr(module, bn).track_running_stats):
            yield prefix, conv, bn
    for name, child in module.named_children():
        yield from _conv_bn_pairs(child, f"{prefix}{name}.")


class InferenceCopy(nn.Module):
    """A frozen eval-mode copy of ``source`` for acting, refreshed whenever ``source`` changes.

    The copy is built once: ``copy.deepcopy(source)``, every ``Conv2d -> BatchNorm2d`` pair
    folded into one convolution (eval-mode BatchNorm is an affine map of the running
    statistics), cast to ``dtype``, 4-d weights stored channels_last, gradients off. Before
    every forward, :meth:`sync` compares the ``(storage pointer, version counter)`` of every
    parameter and buffer of ``source`` with those seen at the last refresh and, if any differs,
    recomputes the copy's weights from ``source`` (one cast per change, not per call). In-place
    updates (optimizer steps, consensus mixes, ``load_state_dict``, BatchNorm statistics of a
    training forward) bump the version counter; ``param.data = ...`` changes the pointer. A
    writer that rebinds ``param.data`` to a tensor and *later* writes into that tensor through
    another alias bypasses both (the rebound parameter keeps its own version counter): call
    :meth:`refresh` after such writes. Optimizers, ``load_state_dict`` and
    :class:`~csar_torchrl.consensus.ConsensusMixer` (which mixes in the agents' own storage)
    all write in place.

    The output equals ``source.eval()(...)`` up to the rounding of ``dtype`` (and of the fold).

    Args:
        source (nn.Module): the master network (float32; it is never modified).

    Keyword Args:
        dtype (torch.dtype): compute dtype of the copy, e.g. ``torch.bfloat16``.
        channels_last (bool): store 4-d weights channels_last.
        fold_batchnorm (bool): fold ``Conv2d -> BatchNorm2d`` pairs.

    Examples:
        >>> import torch
        >>> from csar_torchrl.modules import InferenceCopy, SuctionNet
        >>> net = SuctionNet("lite", heightmap_size=16)
        >>> fast = InferenceCopy(net, dtype=torch.float32)
        >>> c = torch.randint(0, 256, (1, 3, 16, 16), dtype=torch.uint8)
        >>> d = torch.rand(1, 1, 16, 16) * 0.05
        >>> with torch.no_grad():
        ...     torch.allclose(fast(c, d), net.eval()(c, d), atol=1e-4)
        True
        >>> with torch.no_grad():
        ...     _ = net.head[-1].bias.add_(1.0)              # the master changes ...
        ...     torch.allclose(fast(c, d), net(c, d), atol=1e-4)   # ... the copy follows
        True
        >>> fast.num_refreshes
        2
    """

    def __init__(
        self,
        source: nn.Module,
        *,
        dtype: torch.dtype = torch.float32,
        channels_last: bool = True,
        fold_batchnorm: bool = True,
    ) -> None:
        super().__init__()
        if not dtype.is_floating_point:
            raise ValueError(f"InferenceCopy dtype must be floating point, got {dtype}.")
        self._source = [source]  # a list: not registered as a submodule (no double state_dict)
        self.dtype = dtype
        self.channels_last = channels_last
        net = copy.deepcopy(source)
        self._folds: list[tuple[nn.Conv2d, nn.BatchNorm2d, nn.Conv2d]] = []
        folded: set[str] = set()
        if fold_batchnorm:
            for parent, conv, bn in list(_conv_bn_pairs(net)):
                p_copy = net.get_submodule(parent[:-1]) if parent else net
                p_src = source.get_submodule(parent[:-1]) if parent else source
                c = getattr(p_copy, conv)
                if c.bias is None:
                    c.bias = nn.Parameter(torch.zeros(c.out_channels, dtype=c.weight.dtype,
                                                      device=c.weight.device))
                setattr(p_copy, bn, nn.Identity())
                self._folds.append((getattr(p_src, conv), getattr(p_src, bn), c))
                folded |= {f"{parent}{conv}.weight", f"{parent}{conv}.bias"}
                folded |= {f"{parent}{bn}.{k}" for k in ("weight", "bias", "running_mean",
                                                         "running_var", "num_batches_tracked")}
        net.eval().requires_grad_(False)
        for t in list(net.parameters()) + list(net.buffers()):
            if t.is_floating_point():
                t.data = t.data.to(dtype)
                if channels_last and t.ndim == 4:
                    t.data = t.data.contiguous(memory_format=torch.channels_last)
        self.net = net
        src_tensors = dict(source.named_parameters())
        src_tensors.update(source.named_buffers())
        dst_tensors = dict(net.named_parameters())
        dst_tensors.update(net.named_buffers())
        self._copies = [(src_tensors[k], dst_tensors[k]) for k in src_tensors if k not in folded]
        self._watched = list(source.parameters()) + list(source.buffers())
        self._seen: list[tuple[int, int]] | None = None
        self.num_refreshes = 0

    @property
    def source(self) -> nn.Module:
        """The master network this copy follows."""
        return self._source[0]

    def _signature(self) -> list[tuple[int, int]]:
        return [(t.data_ptr(), t._version) for t in self._watched]

    def is_stale(self) -> bool:
        """True if a parameter or buffer of :attr:`source` changed since the last refresh."""
        return self._seen is None or self._signature() != self._seen

    @torch.no_grad()
    def refresh(self) -> None:
        """Recomputes the copy from :attr:`source` (folding BatchNorm, casting once)."""
        for src, dst in self._copies:
            dst.copy_(src)
        for conv, bn, dst in self._folds:
            scale = bn.weight.float() * torch.rsqrt(bn.running_var.float() + bn.eps)
            dst.weight.copy_(conv.weight.float() * scale.view(-1, 1, 1, 1))
            bias = -bn.running_mean.float() if conv.bias is None else (
                conv.bias.float() - bn.running_mean.float())
            dst.bias.copy_(bias * scale + bn.bias.float())
        self._seen = self._signature()
        self.num_refreshes += 1

    def sync(self) -> bool:
        """Refreshes if stale; returns whether it did."""
        if self.is_stale():
            self.refresh()
            return True
        return False

    def train(self, mode: bool = True) -> InferenceCopy:
        """The copy is always in eval mode (it is for acting); ``train()`` is a no-op."""
        return self

    def forward(self, *args, **kwargs):
        self.sync()
        return self.net(*args, **kwargs)
