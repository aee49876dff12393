"""ecogear-sweep: a family of variants (a grid of config overrides, seeds, previews) trained
and evaluated on Ray. spec: the sweep file and its cells; units: the work, one function per
kind; engine: Ray; report: the table, the summary and the plots."""
