"""What differs between two nested settings dicts, as one readable line per leaf.

The trainer names the fields that keep a checkpoint from being resumed, `collect` the settings that keep an
existing file from being reused; both say it the same way: 'env.image_size: 32 -> 48'.
"""


def _flatten(d, prefix=""):
    if not isinstance(d, dict):
        return {prefix.rstrip("."): d}
    out = {}
    for key, value in d.items():
        out.update(_flatten(value, f"{prefix}{key}."))
    return out


def settings_diff(saved: dict, current: dict) -> list[str]:
    """'key: saved -> current' for every differing leaf (nested keys joined with dots), in key order."""
    a, b = _flatten(saved), _flatten(current)
    return [f"{k}: {a.get(k, '<absent>')!r} -> {b.get(k, '<absent>')!r}" for k in sorted(set(a) | set(b))
            if a.get(k, "<absent>") != b.get(k, "<absent>")]
