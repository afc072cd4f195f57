//! The one integration-test binary (linked once for CI).

mod it;
