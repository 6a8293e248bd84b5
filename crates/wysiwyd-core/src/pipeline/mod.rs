//! Pipeline stages, one module per stage, and the core that runs them:
//! decode (transport) -> frustum -> split -> IFST -> mesh -> MDCNet -> [fill] -> unproject -> encode (transport).

pub mod baselines;
pub mod budget;
pub mod claims;
pub mod fill;
pub mod frustum;
pub mod grid;
pub mod ifst_input;
pub mod knn;
pub mod mesh;
pub mod sampling;
pub mod split;
pub mod unproject;
pub mod work;
