"""Pure control core: numpy and scipy only, no I/O, no clocks."""
