//! Pipeline P5 (seed 002, Phenobot): phenotyping a greenhouse row from the image folders of
//! a row-scanning robot, up to plot-level statistics.
//!
//! Per image: fruit instances → a circle per fruit on the longest circular arc of its
//! outline → radius in px and in mm from depth → a depth gate that keeps the front row;
//! ribbons. Per row: phase-correlation registration of a mix weighted towards the fruit
//! segmentation, vertical first (median over a subset of stops), then horizontal between
//! neighbouring column images → one row frame; trusses as 8-connected components of fruit;
//! harvested trusses against a post-harvest row; plots between ribbons; Pearson's r against
//! plot weights. The I/O (folders, journals, images) is in `cutpose phenotype`.
//!
//! # Layout
//! - [`names`] — file-name patterns: time, camera, odometer.
//! - [`circle`] — algebraic circle fit, the longest circular arc.
//! - [`fruit`] — fruit and ribbon observations of one image; radius in mm; depth gate.
//! - [`image`] — the per-image stage over an [`Engine`](crate::engine::Engine).
//! - [`register`] — phase correlation (rustfft), windowed and constrained.
//! - [`chain`] — the whole row: vertical offsets on a subset, columns chained by the odometer.
//! - [`row`] — the row frame, column images, fruit merged across images.
//! - [`truss`] — trusses and harvested trusses.
//! - [`assemble`] — the row's fruit, trusses, ribbons and plots; harvest; weights.
//! - [`plots`] — ribbons, plots, per-plot statistics, Pearson's r.

pub mod assemble;
pub mod chain;
pub mod circle;
pub mod fruit;
pub mod image;
pub mod names;
pub mod plots;
pub mod register;
pub mod row;
pub mod truss;
