//! 3D segmentation (§3.4): back-projection of the views' masks and hard voting, propagation
//! to the points no view decided ([`vote`]), then refinement by class geometry ([`refine`]).

pub mod refine;
pub mod vote;
