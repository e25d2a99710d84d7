//! Two-view geometry: camera, SE(3), correspondences, essential matrix,
//! PnP, triangulation, scale. (Built by the geometry work; see issue 3.)
