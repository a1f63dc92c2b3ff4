"""Analysis of piflog recordings: diffusion KDE, maps, peaks, agreement, crate displacement."""
