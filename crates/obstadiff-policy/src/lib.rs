//! ObstaDiff policies (in progress).
