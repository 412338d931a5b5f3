//! The object templates of the tabletop scenes: each a whole made of parts, some parts made of
//! subparts, every leaf a set of surface primitives in the object's frame (metres, z up, the
//! object standing on z = 0).

/// A surface on which Gaussians are sampled, in the object's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// The side of a z-axis cylinder between `z0` and `z1`, with optional caps.
    Cylinder {
        centre: [f64; 2],
        radius: f64,
        z0: f64,
        z1: f64,
        bottom: bool,
        top: bool,
    },
    /// The faces of an axis-aligned box picked by `faces` (bits −x, +x, −y, +y, −z, +z).
    Cuboid {
        centre: [f64; 3],
        half: [f64; 3],
        faces: u8,
    },
    /// An axis-aligned ellipsoid; `half` −1 keeps the lower half, +1 the upper, 0 all.
    Ellipsoid {
        centre: [f64; 3],
        radii: [f64; 3],
        half: i8,
    },
}

/// All six faces of a cuboid.
pub const ALL_FACES: u8 = 0b11_1111;
/// The top face (+z) of a cuboid.
pub const TOP: u8 = 0b10_0000;
/// The four side faces of a cuboid.
pub const SIDES: u8 = 0b00_1111;

/// How a leaf is coloured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Colour {
    /// The object's colour, scaled by a factor (0.7 = darker).
    Main(f64),
    /// A fixed colour.
    Fixed([f64; 3]),
}

/// One leaf of an object: the Gaussians of its shapes belong to `part`, and to `subpart` if
/// any (otherwise their subpart-level node is the part itself).
#[derive(Debug, Clone, Copy)]
pub struct Leaf {
    pub part: &'static str,
    pub subpart: Option<&'static str>,
    pub shapes: &'static [Shape],
    pub colour: Colour,
}

/// An object kind.
#[derive(Debug, Clone, Copy)]
pub struct Template {
    /// The kind, e.g. `mug`; the whole's query is "`<colour> <kind>`" when `coloured`.
    pub kind: &'static str,
    /// Whether the whole's name carries its colour.
    pub coloured: bool,
    pub leaves: &'static [Leaf],
}

/// Named colours of coloured objects.
pub const PALETTE: [(&str, [f64; 3]); 9] = [
    ("red", [0.78, 0.12, 0.12]),
    ("blue", [0.15, 0.3, 0.75]),
    ("green", [0.2, 0.6, 0.25]),
    ("yellow", [0.9, 0.8, 0.2]),
    ("white", [0.9, 0.9, 0.88]),
    ("black", [0.1, 0.1, 0.12]),
    ("orange", [0.92, 0.5, 0.12]),
    ("purple", [0.5, 0.25, 0.6]),
    ("pink", [0.92, 0.55, 0.7]),
];

const fn cylinder(radius: f64, z0: f64, z1: f64, bottom: bool, top: bool) -> Shape {
    Shape::Cylinder {
        centre: [0.0, 0.0],
        radius,
        z0,
        z1,
        bottom,
        top,
    }
}

const fn cylinder_at(x: f64, y: f64, radius: f64, z0: f64, z1: f64, top: bool) -> Shape {
    Shape::Cylinder {
        centre: [x, y],
        radius,
        z0,
        z1,
        bottom: false,
        top,
    }
}

const fn ellipsoid(centre: [f64; 3], radii: [f64; 3]) -> Shape {
    Shape::Ellipsoid {
        centre,
        radii,
        half: 0,
    }
}

const fn cuboid(centre: [f64; 3], half: [f64; 3], faces: u8) -> Shape {
    Shape::Cuboid {
        centre,
        half,
        faces,
    }
}

const WHITE: Colour = Colour::Fixed([0.92, 0.92, 0.9]);
const LEAF_GREEN: Colour = Colour::Fixed([0.22, 0.55, 0.2]);
const BROWN: Colour = Colour::Fixed([0.4, 0.25, 0.12]);
const DARK: Colour = Colour::Fixed([0.08, 0.08, 0.08]);

/// The object kinds; a scene draws its objects from these without repetition.
pub const TEMPLATES: [Template; 9] = [
    Template {
        kind: "mug",
        coloured: true,
        leaves: &[
            Leaf {
                part: "mug body",
                subpart: None,
                shapes: &[cylinder(0.05, 0.0, 0.1, true, false)],
                colour: Colour::Main(1.0),
            },
            Leaf {
                part: "mug body",
                subpart: Some("mug rim"),
                shapes: &[cylinder(0.051, 0.1, 0.112, false, false)],
                colour: Colour::Main(0.75),
            },
            Leaf {
                part: "mug handle",
                subpart: None,
                shapes: &[ellipsoid([0.065, 0.0, 0.06], [0.02, 0.01, 0.035])],
                colour: Colour::Main(0.85),
            },
        ],
    },
    Template {
        kind: "teapot",
        coloured: true,
        leaves: &[
            Leaf {
                part: "teapot body",
                subpart: None,
                shapes: &[ellipsoid([0.0, 0.0, 0.075], [0.1, 0.1, 0.075])],
                colour: Colour::Main(1.0),
            },
            Leaf {
                part: "teapot lid",
                subpart: None,
                shapes: &[Shape::Ellipsoid {
                    centre: [0.0, 0.0, 0.145],
                    radii: [0.05, 0.05, 0.025],
                    half: 1,
                }],
                colour: Colour::Main(0.8),
            },
            Leaf {
                part: "teapot lid",
                subpart: Some("teapot knob"),
                shapes: &[ellipsoid([0.0, 0.0, 0.178], [0.014, 0.014, 0.012])],
                colour: DARK,
            },
            Leaf {
                part: "teapot spout",
                subpart: None,
                shapes: &[ellipsoid([0.12, 0.0, 0.1], [0.055, 0.014, 0.016])],
                colour: Colour::Main(0.9),
            },
        ],
    },
    Template {
        kind: "book",
        coloured: true,
        leaves: &[
            Leaf {
                part: "book cover",
                subpart: None,
                shapes: &[cuboid([0.0, 0.0, 0.02], [0.1, 0.07, 0.02], 0b11_0001)],
                colour: Colour::Main(1.0),
            },
            Leaf {
                part: "book cover",
                subpart: Some("book title"),
                shapes: &[Shape::Ellipsoid {
                    centre: [0.0, 0.0, 0.0405],
                    radii: [0.05, 0.02, 0.002],
                    half: 1,
                }],
                colour: WHITE,
            },
            Leaf {
                part: "book pages",
                subpart: None,
                shapes: &[cuboid([0.0, 0.0, 0.02], [0.1, 0.07, 0.018], 0b00_1110)],
                colour: Colour::Fixed([0.93, 0.9, 0.8]),
            },
        ],
    },
    Template {
        kind: "lamp",
        coloured: true,
        leaves: &[
            Leaf {
                part: "lamp base",
                subpart: None,
                shapes: &[cylinder(0.07, 0.0, 0.02, false, true)],
                colour: Colour::Main(0.6),
            },
            Leaf {
                part: "lamp pole",
                subpart: None,
                shapes: &[cylinder(0.01, 0.02, 0.24, false, false)],
                colour: Colour::Fixed([0.7, 0.7, 0.72]),
            },
            Leaf {
                part: "lamp shade",
                subpart: None,
                shapes: &[cylinder(0.08, 0.235, 0.33, false, true)],
                colour: Colour::Main(1.0),
            },
            Leaf {
                part: "lamp shade",
                subpart: Some("lamp shade trim"),
                shapes: &[cylinder(0.082, 0.22, 0.235, false, false)],
                colour: Colour::Main(0.6),
            },
        ],
    },
    Template {
        kind: "apple",
        coloured: true,
        leaves: &[
            Leaf {
                part: "apple body",
                subpart: None,
                shapes: &[ellipsoid([0.0, 0.0, 0.045], [0.048, 0.048, 0.045])],
                colour: Colour::Main(1.0),
            },
            Leaf {
                part: "apple stem",
                subpart: None,
                shapes: &[cylinder(0.004, 0.088, 0.11, false, true)],
                colour: BROWN,
            },
            Leaf {
                part: "apple leaf",
                subpart: None,
                shapes: &[ellipsoid([0.018, 0.0, 0.1], [0.02, 0.009, 0.002])],
                colour: LEAF_GREEN,
            },
        ],
    },
    Template {
        kind: "bottle",
        coloured: true,
        leaves: &[
            Leaf {
                part: "bottle body",
                subpart: None,
                shapes: &[cylinder(0.04, 0.0, 0.16, true, true)],
                colour: Colour::Main(1.0),
            },
            Leaf {
                part: "bottle body",
                subpart: Some("bottle label"),
                shapes: &[cylinder(0.041, 0.05, 0.11, false, false)],
                colour: WHITE,
            },
            Leaf {
                part: "bottle neck",
                subpart: None,
                shapes: &[cylinder(0.015, 0.16, 0.22, false, false)],
                colour: Colour::Main(0.9),
            },
            Leaf {
                part: "bottle neck",
                subpart: Some("bottle cap"),
                shapes: &[cylinder(0.017, 0.22, 0.24, false, true)],
                colour: DARK,
            },
        ],
    },
    Template {
        kind: "toy robot",
        coloured: true,
        leaves: &[
            Leaf {
                part: "robot body",
                subpart: None,
                shapes: &[cuboid([0.0, 0.0, 0.08], [0.045, 0.035, 0.06], ALL_FACES)],
                colour: Colour::Main(1.0),
            },
            Leaf {
                part: "robot body",
                subpart: Some("robot chest panel"),
                shapes: &[cuboid([0.047, 0.0, 0.09], [0.002, 0.022, 0.025], 0b00_0010)],
                colour: Colour::Fixed([0.2, 0.75, 0.85]),
            },
            Leaf {
                part: "robot head",
                subpart: None,
                shapes: &[cuboid([0.0, 0.0, 0.175], [0.032, 0.032, 0.032], ALL_FACES)],
                colour: Colour::Main(0.8),
            },
            Leaf {
                part: "robot head",
                subpart: Some("robot eyes"),
                shapes: &[
                    ellipsoid([0.033, 0.012, 0.182], [0.004, 0.007, 0.007]),
                    ellipsoid([0.033, -0.012, 0.182], [0.004, 0.007, 0.007]),
                ],
                colour: DARK,
            },
            Leaf {
                part: "robot arms",
                subpart: None,
                shapes: &[
                    cylinder_at(0.0, 0.048, 0.012, 0.05, 0.13, true),
                    cylinder_at(0.0, -0.048, 0.012, 0.05, 0.13, true),
                ],
                colour: Colour::Fixed([0.6, 0.6, 0.62]),
            },
        ],
    },
    Template {
        kind: "bowl",
        coloured: true,
        leaves: &[
            Leaf {
                part: "bowl",
                subpart: None,
                shapes: &[Shape::Ellipsoid {
                    centre: [0.0, 0.0, 0.06],
                    radii: [0.1, 0.1, 0.06],
                    half: -1,
                }],
                colour: Colour::Main(1.0),
            },
            Leaf {
                part: "bowl",
                subpart: Some("bowl rim"),
                shapes: &[cylinder(0.1, 0.055, 0.066, false, false)],
                colour: Colour::Main(0.7),
            },
            Leaf {
                part: "oranges",
                subpart: None,
                shapes: &[
                    ellipsoid([0.03, 0.02, 0.065], [0.03, 0.03, 0.03]),
                    ellipsoid([-0.035, 0.015, 0.065], [0.03, 0.03, 0.03]),
                    ellipsoid([0.0, -0.035, 0.065], [0.03, 0.03, 0.03]),
                ],
                colour: Colour::Fixed([0.95, 0.55, 0.1]),
            },
        ],
    },
    Template {
        kind: "potted plant",
        coloured: false,
        leaves: &[
            Leaf {
                part: "flower pot",
                subpart: None,
                shapes: &[cylinder(0.06, 0.0, 0.1, true, false)],
                colour: Colour::Fixed([0.7, 0.35, 0.2]),
            },
            Leaf {
                part: "flower pot",
                subpart: Some("pot rim"),
                shapes: &[cylinder(0.063, 0.1, 0.115, false, false)],
                colour: Colour::Fixed([0.6, 0.3, 0.17]),
            },
            Leaf {
                part: "plant leaves",
                subpart: None,
                shapes: &[
                    ellipsoid([0.03, 0.0, 0.15], [0.045, 0.02, 0.006]),
                    ellipsoid([-0.025, 0.025, 0.16], [0.04, 0.02, 0.006]),
                    ellipsoid([0.0, -0.03, 0.17], [0.02, 0.045, 0.006]),
                    cylinder_at(0.0, 0.0, 0.005, 0.1, 0.2, false),
                ],
                colour: LEAF_GREEN,
            },
            Leaf {
                part: "plant leaves",
                subpart: Some("flower"),
                shapes: &[ellipsoid([0.0, 0.0, 0.215], [0.022, 0.022, 0.015])],
                colour: Colour::Fixed([0.9, 0.3, 0.55]),
            },
        ],
    },
];

/// The largest distance of a template's shapes from its z axis (its footprint radius).
pub fn footprint_radius(template: &Template) -> f64 {
    let mut radius: f64 = 0.0;
    for shape in template.leaves.iter().flat_map(|leaf| leaf.shapes) {
        let r = match *shape {
            Shape::Cylinder { centre, radius, .. } => centre[0].hypot(centre[1]) + radius,
            Shape::Cuboid { centre, half, .. } => {
                (centre[0].abs() + half[0]).hypot(centre[1].abs() + half[1])
            }
            Shape::Ellipsoid { centre, radii, .. } => {
                centre[0].hypot(centre[1]) + radii[0].max(radii[1])
            }
        };
        radius = radius.max(r);
    }
    radius
}
