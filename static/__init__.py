"""The operator console and the dashboard (plain HTML/JS/CSS), shipped in the wheel as the
package data of `app.static` (pyproject.toml maps this folder onto it)."""
