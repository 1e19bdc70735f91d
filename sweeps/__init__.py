"""The sweep specs (*.toml) that ship with ukjax: installed as the package data ukjax.sweeps
(see pyproject.toml); ukjax.specs.spec_file(name) finds one. Edit the .toml files here."""
