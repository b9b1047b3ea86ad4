string family
int32 id
int32 hamming
float32 goodness
float32 decision_margin
float64[2] centre       # centre in (x,y) pixel coordinates
float64[8] corners      # corners of tag (x1,y1,x2,y2,...)
float64[9] homography   # homography
