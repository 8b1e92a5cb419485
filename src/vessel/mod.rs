//! The aorta: synthetic anatomically sized root and ascending aorta; surface-mesh import.
