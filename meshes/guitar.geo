// A guitar-shaped container for the shape studies (cases/studies/all_shapes.toml): two
// overlapping disks, radius 28.309 at (-14.154, 0) and 21.232 at (21.232, 0), joined
// (OpenCASCADE). Area 3600 to 0.1 %, like the studies' other containers (a file
// container is used at its own size).
SetFactory("OpenCASCADE");
Disk(1) = {-14.154, 0, 0, 28.309};
Disk(2) = {21.232, 0, 0, 21.232};
BooleanUnion(3) = { Surface{1}; Delete; }{ Surface{2}; Delete; };
