"""fem-granular: finite elements for the Tsimring-Aranson model of vibrated granular layers."""
