//! DREAM-format folders: reading and writing (see the module docs once written).
