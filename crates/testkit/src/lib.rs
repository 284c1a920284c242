//! Test support for coray's crates, used only as a dev-dependency: the one seeded random
//! stream ([`Rng`]), scenes built through the real pipeline (`objects`, `generated`, behind
//! the features of those names, so that a crate low in the stack does not build the ones above
//! it), and a runner for the `coray` binary ([`cli`]).
//!
//! The random streams are part of what the tests assert: a test's inputs (and so the counts and
//! hits it checks) follow from its seed, so [`Rng`] keeps, bit for bit, the two generators the
//! tests were written with.
//!
//! ```
//! use coray_testkit::Rng;
//! let mut a = Rng::lcg(7);
//! let x = a.range(-1.0, 1.0);
//! assert!((-1.0..1.0).contains(&x));
//! // The same seed, the same stream.
//! assert_eq!(Rng::lcg(7).range(-1.0, 1.0), x);
//! ```

pub mod cli;
#[cfg(feature = "generated")]
pub mod generated;
#[cfg(feature = "objects")]
pub mod objects;
mod rng;

pub use rng::Rng;
