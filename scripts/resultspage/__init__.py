"""The results builder behind scripts/results-page.py: it loads the committed cells under
docs/results/ (cells), computes the field's statistics over seeds (stats), names every value a
page may quote (facts, tables), renders the templates under docs/templates/ into the results
pages (render) and draws the figures (figures)."""
