//! Output writers: CSV tables, VTK files for ParaView, PNG plots.
