"""JSON and YAML mappings read strictly: a key given twice is an error, not "the last wins".

``json.loads`` and ``yaml.safe_load`` keep the last value of a repeated key without a
word, so a lander file that says ``clearance_m: 0.3`` and, further down, ``clearance_m:
30`` is silently the second lander (issue 26). Every JSON or YAML file lunarhda reads
from a user (lander files, depth-camera intrinsics) goes through ``load_mapping_text``,
which refuses a repeated key naming it and the file.
"""
from __future__ import annotations

import json

__all__ = ["DuplicateKeyError", "load_json", "load_yaml", "load_mapping_text"]


class DuplicateKeyError(ValueError):
    """A JSON object or YAML mapping that gives the same key twice."""


def _duplicate(key, source: str, where: str = "") -> DuplicateKeyError:
    return DuplicateKeyError(f"{source}: the key {key!r} is given twice{where}; which value is meant is "
                             "unknown: keep one")


def load_json(text: str, source: str):
    """``json.loads`` that refuses an object with a repeated key (``DuplicateKeyError``).

    Parameters
    ----------
    text : str
        The file's text.
    source : str
        Named in the message (the file's path).
    """
    def pairs(items):
        out = {}
        for k, v in items:
            if k in out:
                raise _duplicate(k, source)
            out[k] = v
        return out

    return json.loads(text, object_pairs_hook=pairs)


def load_yaml(text: str, source: str):
    """``yaml.safe_load`` that refuses a mapping with a repeated key (``DuplicateKeyError``,
    naming the key and its line). Needs PyYAML."""
    import yaml

    class _StrictLoader(yaml.SafeLoader):
        pass

    def construct_mapping(loader, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":   # `<<: *base`: explicit keys override it
                continue
            key = loader.construct_object(key_node, deep=True)
            try:
                repeated = key in seen
            except TypeError:       # an unhashable key: safe_load's own error follows
                continue
            if repeated:
                raise _duplicate(key, source, f" (line {key_node.start_mark.line + 1})")
            seen.add(key)
        loader.flatten_mapping(node)
        return loader.construct_mapping(node, deep=deep)

    _StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, construct_mapping)
    return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass


def load_mapping_text(text: str, ext: str, source: str):
    """The document of a ``.json`` (``ext == ".json"``) or YAML file, repeated keys refused."""
    return load_json(text, source) if ext == ".json" else load_yaml(text, source)
