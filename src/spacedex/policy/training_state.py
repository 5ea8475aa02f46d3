"""A training run's resume state as safetensors and JSON, never pickle.

Accelerate's checkpoint helpers pickle the optimizer, the scheduler, the RNG states and every
registered object, and unpickling a planted file runs arbitrary code. Here each file is JSON or
safetensors (a JSON header, then raw tensor bytes), so reading one can only ever yield numbers,
strings, lists and tensors, and each is checked against the live object before it is loaded.

One file per part. ``NAME.safetensors`` holds the part's tensors and, in its header's metadata,
the rest of its state as JSON in which each tensor stands as ``{"$tensor": key}`` (tuples as
``{"$tuple": [...]}``, dicts with non-string keys as ``{"$items": [[k, v], ...]}``);
``NAME.json`` holds a part without tensors. A part's numbers and tensors share one file, written
atomically, so a kill mid-save never pairs one save's numbers with another's tensors.

A training-state directory (``save_training_state`` on the main process, ``save_rng_state`` on
every process):

    model.safetensors      the module's state_dict (the raw weights, not the EMA's)
    optimizer.safetensors  its per-parameter tensors (AdamW's step too); param_groups as JSON
    scheduler.json         the LR scheduler's state_dict (LambdaLR keeps no callables in it)
    ema.safetensors        diffusers' EMAModel: shadow params, its scalar fields as JSON
    scaler.json            the AMP GradScaler, when there is one (fp16)
    rng_R.safetensors      process R's RNG states: python and numpy as JSON, torch CPU and CUDA
                           as uint8 tensors
"""

from __future__ import annotations

import json
import random
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spacedex.errors import InputError
from spacedex.io import atomic_write_bytes, atomic_write_text

FORMAT = "spacedex-training-state"
VERSION = 1
META_KEY = "spacedex"  # the safetensors metadata entry that holds the JSON
MODEL, OPTIMIZER, SCHEDULER = "model.safetensors", "optimizer.safetensors", "scheduler.json"
EMA, SCALER = "ema.safetensors", "scaler.json"
# Files of the older Accelerate layout (optimizer.bin, random_states_0.pkl,
# custom_checkpoint_0.pkl, scaler.pt, ...): pickles, never opened.
PICKLE_SUFFIXES = (".bin", ".pkl", ".pt", ".pth", ".pickle", ".ckpt")
_STEP_DIR = re.compile(r"step_\d{7}")


def rng_name(rank: int) -> str:
    return f"rng_{rank}.safetensors"


# -- one file: a tree of plain values and tensors ------------------------------------------------
def _join(key: str, part: Any) -> str:
    return f"{key}.{part}" if key else str(part)


def _encode(obj: Any, tensors: dict[str, torch.Tensor], key: str) -> Any:
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    if isinstance(obj, torch.Tensor):
        name = key or "tensor"
        while name in tensors:  # "a.b" as one key and as a path: keep both
            name += "#"
        tensors[name] = obj
        return {"$tensor": name}
    if isinstance(obj, tuple):
        return {"$tuple": [_encode(v, tensors, _join(key, i)) for i, v in enumerate(obj)]}
    if isinstance(obj, list):
        return [_encode(v, tensors, _join(key, i)) for i, v in enumerate(obj)]
    if isinstance(obj, dict):
        if all(isinstance(k, str) and not k.startswith("$") for k in obj):
            return {k: _encode(v, tensors, _join(key, k)) for k, v in obj.items()}
        if not all(isinstance(k, int | float | str) for k in obj):
            raise TypeError(f"cannot store dict keys {list(obj)[:3]} at {key!r}")
        return {"$items": [[k, _encode(v, tensors, _join(key, k))] for k, v in obj.items()]}
    raise TypeError(f"cannot store a {type(obj).__name__} at {key!r} in a training state")


def _decode(node: Any, tensors: dict[str, torch.Tensor], used: set[str], path: Path) -> Any:
    if node is None or isinstance(node, bool | int | float | str):
        return node
    if isinstance(node, list):
        return [_decode(v, tensors, used, path) for v in node]
    if not isinstance(node, dict):
        raise InputError(f"{path}: unexpected JSON value {node!r}")
    tags = [k for k in node if k.startswith("$")]
    if not tags:
        return {k: _decode(v, tensors, used, path) for k, v in node.items()}
    if len(node) != 1 or tags[0] not in ("$tensor", "$tuple", "$items"):
        raise InputError(
            f"{path}: unknown entry {sorted(node)}; expected $tensor, $tuple or $items"
        )
    tag, value = tags[0], node[tags[0]]
    if tag == "$tensor":
        if not isinstance(value, str) or value not in tensors:
            raise InputError(f"{path}: refers to a tensor {value!r} the file does not hold")
        used.add(value)
        return tensors[value]
    if not isinstance(value, list):
        raise InputError(f"{path}: {tag} must hold a list, not {type(value).__name__}")
    if tag == "$tuple":
        return tuple(_decode(v, tensors, used, path) for v in value)
    items = {}
    for pair in value:
        ok = isinstance(pair, list) and len(pair) == 2
        if not ok or not isinstance(pair[0], int | float | str | bool):
            raise InputError(f"{path}: $items must be [key, value] pairs with plain keys")
        items[pair[0]] = _decode(pair[1], tensors, used, path)
    return items


def _detached(tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """CPU, contiguous, one storage each: safetensors refuses tensors that share memory."""
    seen, out = set(), {}
    for k, t in tensors.items():
        t = t.detach()
        ptr = (t.device, t.untyped_storage().data_ptr()) if t.numel() else None
        if ptr is not None and ptr in seen:
            t = t.clone()
        seen.add(ptr)
        out[k] = t.cpu().contiguous()
    return out


def save_tree(path: str | Path, tree: Any) -> Path:
    """Write ``tree`` atomically: ``.json`` (no tensors allowed) or ``.safetensors``."""
    from safetensors.torch import save

    path, tensors = Path(path), {}
    doc = {"format": FORMAT, "version": VERSION, "state": _encode(tree, tensors, "")}
    if path.suffix == ".json":
        if tensors:
            raise ValueError(f"{path}: a .json part cannot hold tensors ({sorted(tensors)[:3]})")
        return atomic_write_text(path, json.dumps(doc, indent=1) + "\n")
    meta = {"format": "pt", META_KEY: json.dumps(doc)}
    return atomic_write_bytes(path, save(_detached(tensors), metadata=meta))


def load_tree(path: str | Path, like: Any = None, what: str = "a training state part") -> Any:
    """Read a file of ``save_tree``; with ``like``, check it has the same keys, lengths, kinds
    and tensor shapes and dtypes. Any deviation is an InputError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path} is missing: expected {what} there")
    tensors: dict[str, torch.Tensor] = {}
    try:
        if path.suffix == ".json":
            text = path.read_text(encoding="utf-8")
        else:
            from safetensors import safe_open

            with safe_open(str(path), "pt") as f:
                text = (f.metadata() or {}).get(META_KEY, "")
                tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
        doc = json.loads(text)
    except Exception as e:  # SafetensorError, OSError, UnicodeDecodeError, JSONDecodeError
        raise InputError(f"{path} cannot be read as {what} ({e}); the file is damaged") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or "state" not in doc:
        raise InputError(f"{path} holds no {FORMAT} ({what} expected)")
    if doc.get("version") != VERSION:
        raise InputError(f"{path} has version {doc.get('version')!r}; expected {VERSION}")
    used: set[str] = set()
    tree = _decode(doc["state"], tensors, used, path)
    if used != set(tensors):
        raise InputError(f"{path} holds tensors no entry names: {sorted(set(tensors) - used)[:5]}")
    if like is not None:
        check_like(tree, like, path)
    return tree


def _kind(x: Any) -> str:
    if x is None or isinstance(x, bool | str):
        return type(x).__name__
    if isinstance(x, int | float):
        return "number"
    if isinstance(x, torch.Tensor):
        return f"{x.dtype} tensor of shape {tuple(x.shape)}"
    return type(x).__name__


def check_like(got: Any, want: Any, path: Path, where: str = "state") -> None:
    """Raise InputError unless ``got`` has ``want``'s structure (dict keys, list lengths, value
    kinds, tensor shapes and dtypes)."""
    if isinstance(want, dict) and isinstance(got, dict):
        if set(got) != set(want):
            missing, extra = (
                sorted(set(want) - set(got), key=str),
                sorted(set(got) - set(want), key=str),
            )
            raise InputError(
                f"{path}: {where} has the wrong keys (missing {missing[:5]}, unexpected "
                f"{extra[:5]}); expected the {len(want)} keys of the live object"
            )
        for k in want:
            check_like(got[k], want[k], path, f"{where}[{k!r}]")
    elif isinstance(want, list | tuple) and type(got) is type(want):
        if len(got) != len(want):
            raise InputError(f"{path}: {where} has {len(got)} entries; expected {len(want)}")
        for i, (a, b) in enumerate(zip(got, want, strict=True)):
            check_like(a, b, path, f"{where}[{i}]")
    elif _kind(got) != _kind(want):
        raise InputError(f"{path}: {where} is a {_kind(got)}; expected a {_kind(want)}")


# -- the parts ---------------------------------------------------------------------------------
def _guarded(path: Path, load: Any, *args: Any) -> None:
    """Run a library's load_state_dict; its own refusal (a value out of range) names the file."""
    try:
        load(*args)
    except (ValueError, TypeError, KeyError, RuntimeError) as e:
        raise InputError(f"{path} was refused on loading ({str(e)[:300]})") from None


def restore_module(module: torch.nn.Module, tree: Any, path: Path) -> None:
    check_like(tree, dict(module.state_dict()), path, "weights")
    _guarded(path, module.load_state_dict, tree)


def restore_optimizer(optimizer: torch.optim.Optimizer, tree: Any, path: Path) -> None:
    """param_groups as the live ones; each state tensor a scalar (AdamW's step) or the shape of
    its parameter."""
    live = optimizer.state_dict()
    if not isinstance(tree, dict) or set(tree) != {"state", "param_groups"}:
        raise InputError(f"{path}: expected an optimizer state with 'state' and 'param_groups'")
    check_like(tree["param_groups"], live["param_groups"], path, "param_groups")
    shapes = {}
    for saved, group in zip(tree["param_groups"], optimizer.param_groups, strict=True):
        shapes.update({i: p.shape for i, p in zip(saved["params"], group["params"], strict=True)})
    if not isinstance(tree["state"], dict):
        raise InputError(f"{path}: optimizer 'state' must map parameter ids to their state")
    for i, entry in tree["state"].items():
        if i not in shapes or not isinstance(entry, dict):
            raise InputError(f"{path}: optimizer state for parameter {i!r}, which no group holds")
        for k, v in entry.items():
            if isinstance(v, torch.Tensor) and v.dim() and v.shape != shapes[i]:
                raise InputError(
                    f"{path}: optimizer state[{i}][{k!r}] has shape {tuple(v.shape)}; expected "
                    f"{tuple(shapes[i])}, its parameter's"
                )
    _guarded(path, optimizer.load_state_dict, tree)


def restore_like(obj: Any, tree: Any, path: Path) -> None:
    """Anything whose state_dict has a fixed structure: LR schedulers, the GradScaler."""
    check_like(tree, obj.state_dict(), path)
    _guarded(path, obj.load_state_dict, tree)


def restore_ema(ema: Any, tree: Any, path: Path) -> None:
    """diffusers' EMAModel, kept on the device its shadow parameters are on."""
    device = ema.shadow_params[0].device if ema.shadow_params else None
    check_like(tree, ema.state_dict(), path)
    _guarded(path, ema.load_state_dict, tree)
    if device is not None:
        ema.to(device)


def rng_state() -> dict[str, Any]:
    """This process's RNG states (python, numpy's legacy global, torch CPU, and CUDA's)."""
    version, state, gauss = random.getstate()
    bit_gen, key, pos, has_gauss, cached = np.random.get_state()
    out = {
        "python": {"version": version, "state": list(state), "gauss_next": gauss},
        "numpy": {"bit_generator": bit_gen, "key": key.tolist(), "pos": int(pos),
                  "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
        "torch": torch.get_rng_state(),
    }  # fmt: skip
    if torch.cuda.is_available():
        out["cuda"] = torch.cuda.get_rng_state_all()
    return out


def restore_rng(tree: Any, path: Path) -> None:
    if not isinstance(tree, dict) or not {"python", "numpy", "torch"} <= set(tree):
        raise InputError(f"{path}: expected RNG states 'python', 'numpy' and 'torch'")
    live = rng_state()
    cuda = tree.get("cuda", [])
    # python's gauss_next is None or a float; CUDA's states are checked as they are set.
    if isinstance(tree["python"], dict):
        gauss = tree["python"].get("gauss_next")
        live["python"]["gauss_next"] = 0.0 if isinstance(gauss, float) else None
    live.pop("cuda", None)
    check_like({k: v for k, v in tree.items() if k != "cuda"}, live, path, "rng")
    if not isinstance(cuda, list) or not all(
        isinstance(t, torch.Tensor) and t.dtype == torch.uint8 and t.dim() == 1 for t in cuda
    ):
        raise InputError(f"{path}: rng['cuda'] must be a list of uint8 state tensors")
    py, npy = tree["python"], tree["numpy"]
    try:
        random.setstate((py["version"], tuple(py["state"]), py["gauss_next"]))
        key = np.array(npy["key"], dtype=np.uint32)
        np.random.set_state((npy["bit_generator"], key, npy["pos"], npy["has_gauss"],
                             npy["cached_gaussian"]))  # fmt: skip
        torch.set_rng_state(tree["torch"])
        if torch.cuda.is_available():
            for i, s in enumerate(cuda[: torch.cuda.device_count()]):
                torch.cuda.set_rng_state(s, i)
    except (ValueError, TypeError, OverflowError, RuntimeError) as e:
        raise InputError(f"{path}: an RNG state was refused ({str(e)[:200]})") from None


# -- a training run's state directory --------------------------------------------------------------
def refuse_pickle_layout(directory: str | Path, advice: str) -> None:
    """A state directory of the older Accelerate/pickle layout is refused, never opened."""
    directory = Path(directory)
    names = sorted(p.name for p in directory.iterdir() if p.suffix in PICKLE_SUFFIXES)
    if names:
        raise InputError(
            f"{directory} is a pickle-format training state ({', '.join(names[:3])}) from an "
            f"older SpaceDex, no longer loaded for safety; {advice}"
        )


def save_training_state(
    directory: str | Path,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    ema: Any = None,
    scaler: Any = None,
) -> None:
    """The shared part (the main process's); each process adds its own ``save_rng_state``."""
    d = Path(directory)
    save_tree(d / MODEL, model.state_dict())
    save_tree(d / OPTIMIZER, optimizer.state_dict())
    save_tree(d / SCHEDULER, scheduler.state_dict())
    if ema is not None:
        save_tree(d / EMA, ema.state_dict())
    if scaler is not None:
        save_tree(d / SCALER, scaler.state_dict())


def save_rng_state(directory: str | Path, rank: int = 0) -> None:
    save_tree(Path(directory) / rng_name(rank), rng_state())


def load_training_state(
    directory: str | Path,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    ema: Any = None,
    scaler: Any = None,
    rank: int = 0,
    advice: str = "start a new output directory",
) -> None:
    """Load everything ``save_training_state`` and ``save_rng_state`` wrote, RNG last."""
    d = Path(directory)
    if not d.is_dir():
        raise InputError(f"{d} is missing: expected a training state directory there")
    refuse_pickle_layout(d, advice)
    restore_module(model, load_tree(d / MODEL, what="model weights"), d / MODEL)
    restore_optimizer(optimizer, load_tree(d / OPTIMIZER, what="an optimizer state"), d / OPTIMIZER)
    restore_like(scheduler, load_tree(d / SCHEDULER, what="a scheduler state"), d / SCHEDULER)
    if ema is not None:
        restore_ema(ema, load_tree(d / EMA, what="an EMA state"), d / EMA)
    if scaler is not None:
        restore_like(scaler, load_tree(d / SCALER, what="a GradScaler state"), d / SCALER)
    rng = d / rng_name(rank)
    if not rng.is_file():
        raise InputError(
            f"{rng} is missing: expected process {rank}'s RNG state there (resume with as many "
            "processes as the run had)"
        )
    restore_rng(load_tree(rng, what=f"process {rank}'s RNG state"), rng)


def read_pointer(pointer: str | Path) -> tuple[int, str]:
    """(step, directory name) of a ``state/latest.json``."""
    pointer = Path(pointer)
    try:
        info = json.loads(pointer.read_text(encoding="utf-8"))
        step, name = info["step"], info["dir"]
    except Exception as e:  # OSError, UnicodeDecodeError, JSONDecodeError, TypeError, KeyError
        raise InputError(
            f"{pointer} cannot be read ({type(e).__name__}: {e}); expected "
            '{"step": N, "dir": "step_NNNNNNN"}'
        ) from None
    if not isinstance(step, int) or isinstance(step, bool) or step < 0:
        raise InputError(f"{pointer}: step {step!r} is not a step count")
    if not isinstance(name, str) or not _STEP_DIR.fullmatch(name):
        raise InputError(f"{pointer}: dir {name!r} is not a state directory name (step_NNNNNNN)")
    return step, name
