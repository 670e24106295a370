// Reference disk of the membrane, |x| <= R, for fipy_rafts.
// Units: micrometres. The package sets the constants below through the gmsh
// parser before opening this file (DefineConstant keeps a value that is already set).
//   R            disk radius
//   cell_size    target edge length in the bulk
//   rim_size     target edge length at the rim (= cell_size for no refinement)
//   rim_width    width of the band over which the size grows from rim_size to cell_size
//   region_*     optional refined disk (centre x, y, radius, size); region_r = 0 switches it off
SetFactory("OpenCASCADE");
DefineConstant[ R = 5, cell_size = 0.25, rim_size = 0.25, rim_width = 1,
                region_x = 0, region_y = 0, region_r = 0, region_size = 0.25 ];
Disk(1) = {0, 0, 0, R, R};

Field[1] = Distance;
Field[1].CurvesList = {1};
Field[1].Sampling = 200;
Field[2] = Threshold;
Field[2].InField = 1;
Field[2].SizeMin = rim_size;
Field[2].SizeMax = cell_size;
Field[2].DistMin = 0;
Field[2].DistMax = rim_width;
Field[3] = Ball;
Field[3].XCenter = region_x;
Field[3].YCenter = region_y;
Field[3].Radius = region_r;
Field[3].VIn = (region_r > 0) ? region_size : cell_size;
Field[3].VOut = cell_size;
Field[4] = Min;
Field[4].FieldsList = {2, 3};
Background Field = 4;

Mesh.MeshSizeExtendFromBoundary = 0;
Mesh.MeshSizeFromPoints = 0;
Mesh.MeshSizeFromCurvature = 0;
Mesh.Algorithm = 6; // Frontal-Delaunay
Physical Curve("rim") = {1};
Physical Surface("membrane") = {1};
