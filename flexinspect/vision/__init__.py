"""Pure image functions: segmentation, focus measures, autofocus search, illumination
quality and lead measurement. Nothing here imports ``station/``, ``sim/`` or the CLI."""
