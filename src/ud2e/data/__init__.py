"""Datasets: synthetic humans, FAUST, FAUST_r, DFAUST, CoMA, folders of meshes; pair sampling."""
