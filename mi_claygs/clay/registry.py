"""Clay-image sources: one protocol, one registry, one spec parser.

A *clay source* turns a :class:`~mi_claygs.data.Dataset` into the same dataset
with a clay image attached to every training view (the paper's image-to-clay
step). Sources are chosen by a spec string, the value of ``--clay``::

    rendered                    exact clay from the known mesh (synthetic data)
    folder:PATH                 images from any external image-to-clay model
    folder+paste:PATH           ... with only the masked foreground pasted onto the photo (DTU)
    <adapter>[+opt...][:ARG]    a registered model adapter (e.g. a future OminiControl one)

A model adapter registers a factory with :func:`register_clay_source`; the
factory receives the text after the colon (or ``None``) and the ``+`` options.
The built-in sources (``rendered``, ``folder``) are registered by
:mod:`mi_claygs.clay` when the package is imported.
"""

from __future__ import annotations

from typing import Callable, Protocol, runtime_checkable

from ..data.dataset import Dataset


@runtime_checkable
class ClaySource(Protocol):
    """Something that attaches clay images to a dataset's views."""

    #: The spec name it was registered under.
    name: str

    def attach(self, dataset: Dataset) -> Dataset:
        """Returns ``dataset`` with ``View.load_clay`` set on (at least) every training view.

        Raises:
            ClayError: images missing, unreadable or of the wrong size; the message
                names the files.
        """
        ...


class ClayError(ValueError):
    """Clay images cannot be matched to a dataset, or a clay spec is invalid."""


#: factory(arg, options) -> ClaySource
ClayFactory = Callable[[str | None, frozenset[str]], ClaySource]
_REGISTRY: dict[str, ClayFactory] = {}


def register_clay_source(name: str, factory: ClayFactory, *, replace: bool = False) -> None:
    """Registers a clay source factory under ``name`` (``[a-z0-9_-]+``).

    Raises:
        ValueError: a bad name, or ``name`` is taken and ``replace`` is false.
    """
    if not name or not all(c.isalnum() or c in "-_" for c in name) or name != name.lower():
        raise ValueError(f"register_clay_source(): name {name!r} must be lower-case letters, "
                         f"digits, '-' or '_'")
    if name in _REGISTRY and not replace:
        raise ValueError(f"register_clay_source(): {name!r} is already registered; pass "
                         f"replace=True to override it")
    _REGISTRY[name] = factory


def registered_clay_sources() -> list[str]:
    """Names of the registered sources."""
    return sorted(_REGISTRY)


def parse_clay_spec(spec: str) -> ClaySource:
    """Turns a ``--clay`` value into a :class:`ClaySource` (see module docstring).

    Raises:
        ClayError: empty spec, unknown source (lists the registered ones), or a
            source that rejects its argument.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ClayError(f"--clay {spec!r}: empty; use one of {registered_clay_sources()}, e.g. "
                        f"'rendered' or 'folder:PATH'")
    head, sep, arg = spec.partition(":")
    name, *opts = head.split("+")
    if name not in _REGISTRY:
        raise ClayError(f"--clay {spec!r}: unknown clay source {name!r}; registered: "
                        f"{registered_clay_sources()} (model adapters register with "
                        f"mi_claygs.clay.register_clay_source).")
    return _REGISTRY[name](arg if sep else None, frozenset(o for o in opts if o))


def attach_clay(dataset: Dataset, source: str | ClaySource) -> Dataset:
    """``dataset`` with clay images from ``source`` (a spec string or a source)."""
    src = parse_clay_spec(source) if isinstance(source, str) else source
    out = src.attach(dataset)
    missing = [v.key for v in out.train if not v.has_clay]
    if missing:
        raise ClayError(f"clay source {src.name!r} left {len(missing)} training views without "
                        f"clay: {missing[:8]}{' ...' if len(missing) > 8 else ''}")
    return out

