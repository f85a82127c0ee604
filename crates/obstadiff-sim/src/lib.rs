//! Simulated greenhouse for ObstaDiff (in progress).
