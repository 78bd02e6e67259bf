"""contactprep: HuMoR-style foot contacts for KIT-ML motions, and TEMOS trained with them.

The stages are modules named after the commands (``contactprep.match``, ``.label``,
``.train``, ...). The most used entry points are importable from here; they load lazily
so ``import contactprep`` stays cheap.
"""
__version__ = "0.1.0"

_LAZY = {
    "detect_contacts": ("contactprep.contacts", "detect_contacts"),
    "Contacts": ("contactprep.contacts", "Contacts"),
    "open_shards": ("contactprep.io.shards", "open_shards"),
    "load_manifest": ("contactprep.manifest", "load_manifest"),
    "InputError": ("contactprep.io", "InputError"),
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'contactprep' has no attribute {name!r}")


__all__ = list(_LAZY) + ["__version__"]
