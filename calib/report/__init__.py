"""The HTML report (the top floor): the page, the measurement loop's sections, and the discovery of
finished steps; it reads result objects and draws nothing of its own (figures are in `calib.viz`)."""
