//! # Output writers
//!
//! Everything a run leaves behind for a person or another program:
//!
//! - [`csv`]: streamed CSV tables with units in the column names (`t_s,P_LV_mmHg`);
//! - [`vtk`]: VTK XML files for ParaView (`.vti` image data with cell fields, `.vtp` polydata)
//!   and binary STL for triangle meshes;
//! - [`png`]: an RGB canvas with anti-aliased lines, filled polygons and a built-in 5×7 bitmap
//!   font (no font files), saved with the `png` crate;
//! - [`plot`]: line charts, chart grids and heat maps on that canvas;
//! - [`render`]: a small software 3D renderer (z-buffer, Lambert shading) for pictures of
//!   structures.
//!
//! Every writer validates its input first and reports a bad length, a bad index or a non-finite
//! value as [`crate::error::Error::Output`] naming the field and the position; I/O failures are
//! [`crate::error::Error::Io`] with the path.

pub mod csv;
pub mod font;
pub mod plot;
pub mod png;
pub mod render;
pub mod vtk;

pub use self::csv::CsvWriter;
pub use self::plot::{chart_grid, heatmap, line_chart, Chart, Heatmap, Series};
pub use self::png::{Canvas, Rgb};
pub use self::render::{render_png, Projection, Scene3d, View};
pub use self::vtk::{
    cell_centred_velocity, write_image_data, write_polydata, write_stl, write_structure, write_vessel, Encoding,
};
