"""Qt-free study layer. Sub-packages, from the bottom: ``records`` and ``recording``; ``running``,
``analysis`` and ``export``; ``synthetic``; and :mod:`study.labsettings`, which composes them.
The order is an import-linter contract (pyproject.toml)."""
