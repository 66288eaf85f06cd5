"""The one place that creates onnxruntime sessions.

``ExecutionConfig`` says how a network runs: which execution providers in order of preference
(each a small plugin selected by its ``type``: ``tensorrt`` (fp16 by default), ``cuda``, ``cpu``),
how many intra-op threads, and how much graph optimisation. ``create_session`` turns that into an
``onnxruntime.InferenceSession``; a provider that this onnxruntime build lacks (or that fails to
initialise) is skipped with ONE log line naming what was asked and what is used, and CPU is
always the last resort.

Intra-op threads do not spin (``session.intra_op.allow_spinning = "0"``): spinning threads keep a
core busy for tens of milliseconds after each run and slow whatever runs next (the decoder,
another model, the event loop) -- measured to halve throughput when two models run back to back.
"""
from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Union

from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "CPUProvider",
    "CUDAProvider",
    "TensorRTProvider",
    "ProviderConfig",
    "ExecutionConfig",
    "create_session",
    "resolve_providers",
    "PROVIDER_NAMES",
    "cpu_cores",
    "env_threads",
]

log = logging.getLogger(__name__)


class _Provider(BaseModel):
    model_config = ConfigDict(extra="forbid")

    #: the onnxruntime name of this provider
    ort_name: ClassVar[str] = ""

    def ort_options(self) -> dict[str, Any]:
        return {}


class CPUProvider(_Provider):
    type: Literal["cpu"] = "cpu"
    ort_name: ClassVar[str] = "CPUExecutionProvider"


class CUDAProvider(_Provider):
    type: Literal["cuda"] = "cuda"
    ort_name: ClassVar[str] = "CUDAExecutionProvider"
    device_id: int = 0
    cudnn_conv_algo_search: Literal["EXHAUSTIVE", "HEURISTIC", "DEFAULT"] = "HEURISTIC"

    def ort_options(self) -> dict[str, Any]:
        return {"device_id": self.device_id, "cudnn_conv_algo_search": self.cudnn_conv_algo_search}


class TensorRTProvider(_Provider):
    type: Literal["tensorrt"] = "tensorrt"
    ort_name: ClassVar[str] = "TensorrtExecutionProvider"
    device_id: int = 0
    fp16: bool = True
    #: where built engines are cached (building one takes minutes on a Jetson); None = no cache
    engine_cache_dir: str | None = None
    max_workspace_size: int = 1 << 30

    def ort_options(self) -> dict[str, Any]:
        opts: dict[str, Any] = {
            "device_id": self.device_id,
            "trt_fp16_enable": self.fp16,
            "trt_max_workspace_size": self.max_workspace_size,
        }
        if self.engine_cache_dir:
            opts["trt_engine_cache_enable"] = True
            opts["trt_engine_cache_path"] = self.engine_cache_dir
        return opts


ProviderConfig = Annotated[Union[TensorRTProvider, CUDAProvider, CPUProvider], Field(discriminator="type")]
PROVIDER_NAMES = ("tensorrt", "cuda", "cpu")

_GRAPH_LEVELS = {
    "disable": "ORT_DISABLE_ALL",
    "basic": "ORT_ENABLE_BASIC",
    "extended": "ORT_ENABLE_EXTENDED",
    "all": "ORT_ENABLE_ALL",
}


def cpu_cores() -> int:
    """The CPU cores this process may run on (its affinity, which a container's CPU set limits)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def env_threads() -> int | None:
    """``GESTURE_INTRA_OP_THREADS``, when set: intra-op threads for every session."""
    env = os.environ.get("GESTURE_INTRA_OP_THREADS")
    return max(1, int(env)) if env else None


def _default_threads() -> int:
    return env_threads() or max(1, min(4, cpu_cores()))


class ExecutionConfig(BaseModel):
    """How a network runs. The default is CPU only, which is what the tests use."""

    model_config = ConfigDict(extra="forbid")

    providers: list[ProviderConfig] = Field(default_factory=lambda: [CPUProvider()])
    #: intra-op threads (None: ``GESTURE_INTRA_OP_THREADS`` or min(4, cores))
    intra_op_threads: int | None = Field(default=None, ge=1)
    inter_op_threads: int = Field(default=1, ge=1)
    #: keep idle intra-op threads spinning; off by default (see module doc)
    allow_spinning: bool = False
    graph_optimization: Literal["disable", "basic", "extended", "all"] = "all"

    @classmethod
    def preferred(cls, **kwargs: Any) -> "ExecutionConfig":
        """TensorRT fp16, then CUDA, then CPU: what a GPU deployment asks for."""
        return cls(providers=[TensorRTProvider(), CUDAProvider(), CPUProvider()], **kwargs)

    @classmethod
    def from_names(cls, names: str | list[str], **kwargs: Any) -> "ExecutionConfig":
        """``"tensorrt,cuda,cpu"`` (or a list) -> config with default options for each."""
        if isinstance(names, str):
            names = [n.strip() for n in names.split(",") if n.strip()]
        unknown = [n for n in names if n not in PROVIDER_NAMES]
        if unknown:
            raise ValueError(f"unknown execution provider {unknown[0]!r}; known: {', '.join(PROVIDER_NAMES)}")
        return cls(providers=[{"type": n} for n in names], **kwargs)

    @property
    def threads(self) -> int:
        return self.intra_op_threads or _default_threads()


def _available_providers() -> list[str]:
    import onnxruntime as ort

    return list(ort.get_available_providers())


def resolve_providers(
    execution: ExecutionConfig, available: list[str] | None = None
) -> tuple[list[tuple[str, dict[str, Any]]], list[str]]:
    """The providers to hand to onnxruntime, in order, and the requested ones that are missing.

    CPU is appended when not asked for, so a session can always be made.
    """
    available = _available_providers() if available is None else available
    chosen: list[tuple[str, dict[str, Any]]] = []
    missing: list[str] = []
    for p in execution.providers:
        if p.ort_name in available:
            if p.ort_name not in [c[0] for c in chosen]:
                chosen.append((p.ort_name, p.ort_options()))
        else:
            missing.append(p.type)
    if "CPUExecutionProvider" not in [c[0] for c in chosen]:
        chosen.append(("CPUExecutionProvider", {}))
    return chosen, missing


def session_options(execution: ExecutionConfig):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = execution.threads
    so.inter_op_num_threads = execution.inter_op_threads
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = getattr(ort.GraphOptimizationLevel, _GRAPH_LEVELS[execution.graph_optimization])
    so.add_session_config_entry("session.intra_op.allow_spinning", "1" if execution.allow_spinning else "0")
    so.add_session_config_entry("session.inter_op.allow_spinning", "1" if execution.allow_spinning else "0")
    so.log_severity_level = 3  # onnxruntime's own warnings (e.g. provider fallbacks) go through our one line
    return so


def create_session(model_path: str | Path, execution: ExecutionConfig | None = None):
    """An ``onnxruntime.InferenceSession`` for ``model_path`` configured by ``execution``.

    Logs one line (warning) when a requested provider is missing or could not be initialised,
    saying which providers the session really uses.
    """
    import onnxruntime as ort

    execution = execution or ExecutionConfig()
    path = Path(model_path)
    if not path.is_file():
        raise FileNotFoundError(f"model file not found: {path}")
    providers, missing = resolve_providers(execution)
    session = ort.InferenceSession(
        str(path),
        sess_options=session_options(execution),
        providers=[p[0] for p in providers],
        provider_options=[p[1] for p in providers],
    )
    used = session.get_providers()
    # A provider can be compiled in but fail to initialise (no driver, no libcudnn): onnxruntime
    # then silently drops it, so compare what we asked for with what the session reports.
    failed = [name for name, _ in providers if name not in used and name != "CPUExecutionProvider"]
    requested = [p.type for p in execution.providers]
    if missing or failed:
        names = {p.ort_name: p.type for p in execution.providers}
        lost = missing + [names.get(f, f) for f in failed]
        log.warning(
            "%s: execution provider%s %s not available; asked for %s, using %s",
            path.name, "s" if len(lost) > 1 else "", ", ".join(lost), " -> ".join(requested),
            " -> ".join(u.replace("ExecutionProvider", "").lower() for u in used),
        )
    return session
