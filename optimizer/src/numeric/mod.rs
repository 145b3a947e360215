//! Small numerical tools shared by the rest of the crate: cubic-spline resampling and the
//! portable, serialisable random-number generator every random draw goes through.

pub mod rng;
pub mod spline;

pub use rng::SeededRng;
pub use spline::CubicSpline;
