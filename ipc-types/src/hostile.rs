//! The numbers a careless or hostile input brings, one definition for every pure core's
//! property tests (feature `hostile`, for tests only): NaN, ±infinity, ±1e308, a subnormal, zero,
//! any bit pattern, and a typical range of the quantity.

use proptest::prelude::*;

/// Any `f64` with the hostile values mixed in, and values in `low..high` (the quantity's
/// ordinary range, so the cores' normal paths are covered too).
pub fn f64_around(low: f64, high: f64) -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>(),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(1e308),
        Just(-1e308),
        Just(f64::MIN_POSITIVE / 2.0),
        Just(0.0),
        low..high,
    ]
}

/// The same for `f32`.
pub fn f32_around(low: f32, high: f32) -> impl Strategy<Value = f32> {
    prop_oneof![
        any::<f32>(),
        Just(f32::NAN),
        Just(f32::INFINITY),
        Just(f32::NEG_INFINITY),
        Just(f32::MIN_POSITIVE / 2.0),
        Just(0.0),
        low..high,
    ]
}
