"""What the commands write and draw: result files (:mod:`.results`), written whole through
a temporary name (:mod:`.outfiles`); study exports (:mod:`.export`); figures
(:mod:`.plots`, from the arrays of :mod:`.figure_data`), drawn in a second process by the
command line (:mod:`.plotter`)."""
