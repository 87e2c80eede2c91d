"""The shipped effects presets as files (package data; study.synthetic.effects reads them)."""
