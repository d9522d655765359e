"""The one LLM interface of kkanbu, its implementations and the fallback chain.

A ``Generator`` turns a ``GenerationRequest`` (system text, chat messages, expected JSON keys, a token
budget) into raw text. The chain tries generators in order; the reply is parsed defensively
(malformed JSON, missing keys, confidence outside [0, 1], refusals, timeouts) and any failure falls
back to the next generator. The outcome records which generator answered and why earlier ones failed.

Implementations:

* ``CallableGenerator(complete)`` — wraps ``complete(system, messages, max_tokens) -> str`` (sync or
  async). The MCP server implements ``complete`` with MCP sampling; this library never imports mcp.
* ``PresampledGenerator(text, request_digest=...)`` — a reply the server already obtained (e.g. via
  ``Resolve``/``Sample`` before the tool body ran). With a digest, a reply sampled for a different
  prompt than the one the library now builds is refused as ``stale``.
* ``OpenAICompatGenerator`` — an OpenAI-compatible ``/chat/completions`` endpoint configured by
  ``KKANBU_LLM_URL``, ``KKANBU_LLM_MODEL`` and ``KKANBU_LLM_API_KEY`` (llama.cpp, vLLM, ...).
* ``DeterministicGenerator(fn)`` — the grounded, LLM-free fallback each operation supplies.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import hashlib
import inspect
import json
import math
import os
import re
import time
import urllib.error
import urllib.request
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from .errors import ConfigurationError, GenerationError
from .models import Attempt

CompleteFn = Callable[[str, list[dict], int], "str | Awaitable[str]"]


@dataclass(frozen=True)
class GenerationRequest:
    """What to generate. ``messages`` are ``{"role": "user"|"assistant", "content": str}``."""

    purpose: str
    system: str
    messages: tuple[dict, ...]
    expected_keys: tuple[str, ...] = ()
    json_schema: dict | None = None
    max_tokens: int = 700

    def digest(self) -> str:
        """A stable hash of the prompt, to tie a presampled reply to the request it answers."""
        blob = json.dumps([self.purpose, self.system, list(self.messages), self.max_tokens],
                          sort_keys=True, ensure_ascii=False)
        return hashlib.sha256(blob.encode()).hexdigest()

    def message_list(self) -> list[dict]:
        return [dict(m) for m in self.messages]


@dataclass(frozen=True)
class GenerationReply:
    text: str
    generator: str
    model: str = ""


@runtime_checkable
class Generator(Protocol):
    name: str

    def generate(self, request: GenerationRequest) -> GenerationReply: ...


@dataclass
class ChainOutcome:
    value: dict
    generator: str
    attempts: list[Attempt] = field(default_factory=list)


# --- implementations ------------------------------------------------------------------------------
class CallableGenerator:
    """Wraps ``complete(system, messages, max_tokens) -> str`` (a plain or ``async def`` callable)."""

    def __init__(self, complete: CompleteFn, name: str = "mcp_sampling",
                 timeout_s: float = 60.0) -> None:
        self.complete, self.name, self.timeout_s = complete, name, timeout_s
        self.is_async = inspect.iscoroutinefunction(complete) or inspect.iscoroutinefunction(
            getattr(complete, "__call__", None))

    def generate(self, request: GenerationRequest) -> GenerationReply:
        args = (request.system, request.message_list(), request.max_tokens)
        if self.is_async:
            try:
                asyncio.get_running_loop()
            except RuntimeError:
                text = asyncio.run(asyncio.wait_for(self.complete(*args), self.timeout_s))
            else:
                raise GenerationError("async complete() called from a running event loop; "
                                      "use answer_async() (the *_async variant of the library call)")
            return GenerationReply(_as_text(text), self.name)
        pool = concurrent.futures.ThreadPoolExecutor(max_workers=1)
        try:
            fut = pool.submit(self.complete, *args)
            try:
                text = fut.result(timeout=self.timeout_s)
            except concurrent.futures.TimeoutError:
                raise GenerationError(f"timeout after {self.timeout_s:g} s") from None
        finally:
            pool.shutdown(wait=False)
        return GenerationReply(_as_text(text), self.name)

    async def agenerate(self, request: GenerationRequest) -> GenerationReply:
        import anyio

        args = (request.system, request.message_list(), request.max_tokens)
        try:
            with anyio.fail_after(self.timeout_s):
                if self.is_async:
                    text = await self.complete(*args)
                else:
                    text = await anyio.to_thread.run_sync(lambda: self.complete(*args),
                                                          abandon_on_cancel=True)
        except TimeoutError:
            raise GenerationError(f"timeout after {self.timeout_s:g} s") from None
        return GenerationReply(_as_text(text), self.name)


class PresampledGenerator:
    """A reply obtained before the library call (MCP ``Resolve``/``Sample``). ``text`` may be None
    (the client offered no sampling), which is recorded as a failure and skipped."""

    def __init__(self, text: str | None, name: str = "mcp_sampling",
                 request_digest: str | None = None, reason_if_missing: str = "") -> None:
        self.text, self.name, self.request_digest = text, name, request_digest
        self.reason_if_missing = reason_if_missing

    def generate(self, request: GenerationRequest) -> GenerationReply:
        if self.text is None:
            raise GenerationError(self.reason_if_missing or "no presampled reply (client has no "
                                                            "sampling capability)")
        if self.request_digest and self.request_digest != request.digest():
            raise GenerationError("stale: the reply was sampled for a different prompt "
                                  f"({self.request_digest[:12]} vs {request.digest()[:12]}); "
                                  "the graph or session changed in between")
        return GenerationReply(_as_text(self.text), self.name)


class OpenAICompatGenerator:
    """POSTs to ``{url}/chat/completions`` (``url`` may also be the full endpoint)."""

    name = "openai_compat"

    def __init__(self, url: str, model: str, api_key: str | None = None,
                 timeout_s: float = 60.0, temperature: float = 0.0) -> None:
        if not url.startswith(("http://", "https://")):
            raise ConfigurationError(f"KKANBU_LLM_URL {url!r} must start with http:// or https://")
        if not model:
            raise ConfigurationError("KKANBU_LLM_MODEL is empty; set the model name the endpoint "
                                     "serves (e.g. 'qwen2.5-7b-instruct')")
        self.url = url.rstrip("/")
        if not self.url.endswith("/chat/completions"):
            self.url += "/chat/completions"
        self.model, self.api_key, self.timeout_s = model, api_key, timeout_s
        self.temperature = temperature

    @classmethod
    def from_env(cls, env: dict | None = None, timeout_s: float = 60.0) -> "OpenAICompatGenerator | None":
        """The endpoint configured by environment, or None when ``KKANBU_LLM_URL`` is unset."""
        env = os.environ if env is None else env
        url = env.get("KKANBU_LLM_URL", "").strip()
        if not url:
            return None
        return cls(url, env.get("KKANBU_LLM_MODEL", "").strip(),
                   env.get("KKANBU_LLM_API_KEY") or None, timeout_s)

    def generate(self, request: GenerationRequest) -> GenerationReply:
        body = {"model": self.model, "max_tokens": request.max_tokens,
                "temperature": self.temperature,
                "messages": [{"role": "system", "content": request.system}, *request.message_list()]}
        headers = {"Content-Type": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        req = urllib.request.Request(self.url, json.dumps(body).encode(), headers, method="POST")
        try:
            with urllib.request.urlopen(req, timeout=self.timeout_s) as resp:
                payload = json.loads(resp.read().decode("utf-8"))
        except urllib.error.HTTPError as exc:
            raise GenerationError(f"HTTP {exc.code} from {self.url}") from None
        except (TimeoutError, urllib.error.URLError) as exc:
            reason = getattr(exc, "reason", exc)
            kind = "timeout" if isinstance(exc, TimeoutError) or "timed out" in str(reason) else "unreachable"
            raise GenerationError(f"{kind}: {self.url} ({reason})") from None
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise GenerationError(f"endpoint {self.url} returned a body that is not JSON") from None
        try:
            text = payload["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError):
            raise GenerationError(f"endpoint reply has no choices[0].message.content: "
                                  f"{json.dumps(payload)[:120]}") from None
        return GenerationReply(_as_text(text), self.name, str(payload.get("model", self.model)))


class DeterministicGenerator:
    """The LLM-free fallback: ``fn(request) -> dict`` computed from the graph; never fails."""

    def __init__(self, fn: Callable[[GenerationRequest], dict], name: str = "deterministic") -> None:
        self.fn, self.name = fn, name

    def generate(self, request: GenerationRequest) -> GenerationReply:
        return GenerationReply(json.dumps(self.fn(request)), self.name)


def _as_text(text: Any) -> str:
    if not isinstance(text, str):
        raise GenerationError(f"generator returned {type(text).__name__}, not text")
    return text


# --- defensive parsing ----------------------------------------------------------------------------
_REFUSAL = re.compile(r"^\s*(i'?m sorry|i am sorry|sorry, i|i cannot|i can'?t (help|assist|answer)"
                      r"|as an ai|i am unable|i'?m unable|i won'?t)", re.I)
_FENCE = re.compile(r"```(?:json)?\s*(.*?)```", re.S)


def extract_json(text: str) -> dict:
    """The first JSON object in ``text`` (code fences and prose around it tolerated)."""
    if not text or not text.strip():
        raise GenerationError("empty reply")
    candidates = [m.group(1) for m in _FENCE.finditer(text)] + [text]
    for cand in candidates:
        start = cand.find("{")
        while start != -1:
            try:
                obj, _ = json.JSONDecoder().raw_decode(cand[start:])
            except json.JSONDecodeError:
                start = cand.find("{", start + 1)
                continue
            if isinstance(obj, dict):
                return obj
            start = cand.find("{", start + 1)
    if _REFUSAL.search(text):
        raise GenerationError(f"refusal: {text.strip()[:80]!r}")
    raise GenerationError(f"malformed JSON: {text.strip()[:80]!r}")


def unit_value(obj: dict, key: str) -> float:
    v = obj.get(key)
    if isinstance(v, str):
        try:
            v = float(v.strip())
        except ValueError:
            raise GenerationError(f"{key} {obj.get(key)!r} is not a number") from None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
        raise GenerationError(f"{key} {obj.get(key)!r} is not a number")
    if not 0.0 <= v <= 1.0:
        raise GenerationError(f"{key} {v!r} is outside [0, 1]")
    return float(v)


def text_value(obj: dict, key: str, required: bool = True) -> str:
    v = obj.get(key, "")
    if not isinstance(v, str):
        raise GenerationError(f"{key} is {type(v).__name__}, not text")
    if required and not v.strip():
        raise GenerationError(f"{key} is missing or empty")
    if key in ("answer", "question") and _REFUSAL.search(v):
        raise GenerationError(f"refusal: {v.strip()[:80]!r}")
    return v.strip()


# --- the chain ------------------------------------------------------------------------------------
Parser = Callable[[str], dict]


def _accept(value: dict, check: Callable[[dict], str | None] | None) -> dict:
    reason = check(value) if check else None
    if reason:
        raise GenerationError(reason)
    return value


def _failure(gen: Any, exc: Exception, t0: float) -> Attempt:
    # A generator's own bug or transport error must not break kkanbu: it is recorded and skipped.
    msg = str(exc) if isinstance(exc, GenerationError) else f"{type(exc).__name__}: {exc}"
    return Attempt(generator=gen.name, ok=False, error=msg[:300], seconds=round(time.perf_counter() - t0, 4))


def _success(gen: Any, value: dict, attempts: list[Attempt], t0: float) -> ChainOutcome:
    attempts.append(Attempt(generator=gen.name, ok=True, seconds=round(time.perf_counter() - t0, 4)))
    return ChainOutcome(value, gen.name, attempts)


def _all_failed(attempts: list[Attempt]) -> GenerationError:
    return GenerationError("every generator failed: " + "; ".join(f"{a.generator}: {a.error}" for a in attempts))


def run_chain(generators: Sequence[Any], request: GenerationRequest, parse: Parser,
              check: Callable[[dict], str | None] | None = None) -> ChainOutcome:
    """Try each generator in turn; the first reply that parses (and passes ``check``, which returns
    a rejection reason or None) wins. Raises ``GenerationError`` only if every generator failed."""
    attempts: list[Attempt] = []
    for gen in generators:
        t0 = time.perf_counter()
        try:
            value = _accept(parse(gen.generate(request).text), check)
        except Exception as exc:
            attempts.append(_failure(gen, exc, t0))
            continue
        return _success(gen, value, attempts, t0)
    raise _all_failed(attempts)


async def arun_chain(generators: Sequence[Any], request: GenerationRequest, parse: Parser,
                     check: Callable[[dict], str | None] | None = None) -> ChainOutcome:
    """``run_chain`` for async callers: async-capable generators are awaited, others run in a thread."""
    import anyio

    attempts: list[Attempt] = []
    for gen in generators:
        t0 = time.perf_counter()
        try:
            if hasattr(gen, "agenerate"):
                reply = await gen.agenerate(request)
            elif isinstance(gen, (PresampledGenerator, DeterministicGenerator)):
                reply = gen.generate(request)
            else:
                reply = await anyio.to_thread.run_sync(gen.generate, request)
            value = _accept(parse(reply.text), check)
        except Exception as exc:
            attempts.append(_failure(gen, exc, t0))
            continue
        return _success(gen, value, attempts, t0)
    raise _all_failed(attempts)


def as_generators(llm: Any, timeout_s: float = 60.0, env: dict | None = None) -> list[Any]:
    """Normalise what a caller passes as ``llm`` into the chain's head (without the deterministic
    tail): None → the env endpoint if configured; a callable → CallableGenerator; a str → a
    presampled reply; a Generator or a list of any of these → as given, env endpoint appended."""
    items = [] if llm is None else list(llm) if isinstance(llm, (list, tuple)) else [llm]
    gens: list[Any] = []
    for item in items:
        if isinstance(item, str):
            gens.append(PresampledGenerator(item))
        elif hasattr(item, "generate") and hasattr(item, "name"):
            gens.append(item)
        elif callable(item):
            gens.append(CallableGenerator(item, timeout_s=timeout_s))
        else:
            raise ConfigurationError(f"llm {item!r:.60} is not a Generator, callable or str")
    try:
        env_gen = OpenAICompatGenerator.from_env(env, timeout_s=timeout_s)
    except ConfigurationError as exc:
        env_gen = PresampledGenerator(None, name="openai_compat", reason_if_missing=str(exc))
    if env_gen is not None and not any(isinstance(g, OpenAICompatGenerator) for g in gens):
        gens.append(env_gen)
    return gens
