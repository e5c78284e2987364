"""The glue users import: HPNet forecasts as torchrl modules and transforms and as a PettingZoo
wrapper."""
