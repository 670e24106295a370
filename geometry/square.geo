// Square [-L/2, L/2]^2 for benchmark problems of fipy_rafts (units: micrometres).
// The package sets the constants below through the gmsh parser before opening this file.
SetFactory("OpenCASCADE");
DefineConstant[ L = 10, cell_size = 0.25 ];
Rectangle(1) = {-L/2, -L/2, 0, L, L};
Mesh.MeshSizeMax = cell_size;
Mesh.MeshSizeMin = cell_size;
Mesh.MeshSizeFromPoints = 0;
Mesh.MeshSizeFromCurvature = 0;
Mesh.Algorithm = 6;
Physical Curve("boundary") = {1, 2, 3, 4};
Physical Surface("domain") = {1};
